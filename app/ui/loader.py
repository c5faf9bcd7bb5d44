"""Work off the UI thread with progress and cancel (`Job`), and loading a face and its statistics
with it (`Loader`; SPEC §8: the UI never freezes).

The built-in demo (face maps and default statistics entry) is computed once and then cached in
the user cache folder as HDF5, so later starts are drawable within a couple of seconds.
"""

from __future__ import annotations

import dataclasses
import os
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from PySide6.QtCore import QObject, QStandardPaths, QThread, Signal

from app import __version__
from app.engine import conventions

DEMO = "demo"
DEMO_SIZE = conventions.DEFAULT_SIZE


@dataclasses.dataclass
class Assets:
    """Everything a session needs: face maps, statistics, the mesh's per-vertex base frames
    (normal and UV tangents the maps are relative to; None for a face with maps only) and references."""

    face: Any
    stats: Any
    normal: np.ndarray | None
    tangent_u: np.ndarray | None
    tangent_v: np.ndarray | None
    face_ref: Any
    stats_ref: str
    coverage: np.ndarray | None = None  # per vertex: 1 where the maps hold the surface


def cache_dir() -> Path:
    """The user cache folder of the app (created on demand)."""
    path = Path(QStandardPaths.writableLocation(QStandardPaths.StandardLocation.CacheLocation) or
                Path.home() / ".cache" / "wrinkle-studio")
    path.mkdir(parents=True, exist_ok=True)
    return path


def _demo_face(size: int, say: Callable[[float, str], None]):
    from app.engine import demo, facemaps

    cached = cache_dir() / f"demo-face-{__version__}-{size}.h5"
    if cached.is_file():
        try:
            return facemaps.load_facemaps(cached), None
        except (OSError, ValueError, KeyError):
            cached.unlink(missing_ok=True)
    say(0.05, "modelling the demo head")
    return demo.demo_face(size), cached


def demo_store_path(size: int = DEMO_SIZE) -> Path:
    """The HDF5 library in the user cache that holds the built-in demo entry."""
    return cache_dir() / f"demo-stats-{__version__}-{size}.h5"


def demo_entry_uri(size: int = DEMO_SIZE) -> str:
    """`STORE#NAME` of the built-in demo entry (listed in the library dock by default)."""
    from app.engine.demo import DEMO_ENTRY

    return f"h5:{demo_store_path(size)}#{DEMO_ENTRY}"


def _demo_stats(size: int, say: Callable[[float, str], None]):
    from app.engine import demo, profiles, template
    from app.engine.placement import identity_placement
    from stats_library.stores.hdf5 import HDF5Store

    store = HDF5Store(demo_store_path(size))
    try:
        return store.get(demo.DEMO_ENTRY), None
    except (OSError, ValueError, KeyError):
        pass
    say(0.4, "extracting the default wrinkle statistics (first start only)")
    normals, mask = demo.demo_normals(size)
    stats = profiles.extract_statistics(normals, mask, identity_placement(template.default_template()),
                                        source={"file": "built-in demo example face", "sha256": ""},
                                        description="procedural demo example face")
    return stats, store


def face_load_options(face_ref: dict[str, Any], source: str = "face") -> dict[str, Any]:
    """`facemaps.load_face` keywords of a face reference `{"path", "landmarks", "size", "photo",
    "texture", "displacement", "uv", "flip_v", "flip_u", "flip_green", "placement"}` (all but
    "path" optional; the options of SPEC §12 `--size`, `--photo`, `--texture`, `--displacement`,
    `--uv`, `--flip-v`, `--flip-u`, `--flip-green`; "flip_v" / "flip_u" absent: found by the
    engine; "landmarks" a file or `{name: point}` in the source's coordinates, "placement" a
    template placement dict that replaces the one made from the landmarks).

    Raises ValueError naming `source` and the key for a value of the wrong kind, so a hand-edited
    project fails with one clear message rather than deep in the loader.
    """
    def bad(key: str, what: str) -> ValueError:
        return ValueError(f"{source}: face \"{key}\" must be {what}, not {face_ref[key]!r}")

    if face_ref.get("texture") is not None and not isinstance(face_ref["texture"], str):
        raise bad("texture", "a file path")
    marks = face_ref.get("landmarks")
    if isinstance(marks, dict):
        from app.engine.landmarks import validate_landmarks

        validate_landmarks(marks, source=f"{source}: face \"landmarks\"")
    elif marks is not None and not isinstance(marks, str):
        raise bad("landmarks", "a file path or {name: point}")
    if face_ref.get("placement") is not None:
        from app.engine.placement import placement_from_dict

        placement_from_dict(face_ref["placement"], source=f"{source}: face \"placement\"")
    size = face_ref.get("size")
    if size is not None and (isinstance(size, bool) or not isinstance(size, int) or not 16 <= size <= 16384):
        raise bad("size", "a whole number of pixels in 16..16384")
    strength = face_ref.get("displacement")
    if strength is not None and (isinstance(strength, bool) or not isinstance(strength, (int, float))
                                 or not strength > 0):
        raise bad("displacement", "a positive strength in pixels")
    if face_ref.get("uv") is not None and face_ref["uv"] not in ("own", "ellipsoid"):
        raise bad("uv", '"own" or "ellipsoid"')
    for key in ("photo", "flip_v", "flip_u", "flip_green"):
        if face_ref.get(key) is not None and not isinstance(face_ref[key], bool):
            raise bad(key, "true or false")
    options: dict[str, Any] = {"size": size or DEMO_SIZE, "photo": bool(face_ref.get("photo"))}
    if face_ref.get("texture") is not None:
        options["texture"] = face_ref["texture"]
    if strength is not None:
        options["displacement"] = float(strength)
    if face_ref.get("uv") is not None:
        options["uv"] = face_ref["uv"]
    options["flip_green"] = bool(face_ref.get("flip_green"))
    for key in ("flip_v", "flip_u"):  # absent: found from the texture and the landmarks
        if face_ref.get(key) is not None:
            options[key] = face_ref[key]
    return options


def load_assets(face_ref: Any, stats_ref: str,
                say: Callable[[float, str], None]) -> tuple[Assets, list[Callable[[], None]]]:
    """Face (`"demo"` or `{"path", "landmarks", "size", "photo", "texture", "displacement", "uv",
    "flip_v", "flip_green"}`, see `face_load_options`) and statistics (`"demo"` or `STORE#NAME`),
    plus the demo-cache writes still to do (run them after the UI has what it needs)."""
    from app.engine import demo, facemaps, strokes, synthesis
    from app.engine.faces import load_face
    from app.engine.views import vertex_coverage, vertex_frames
    from stats_library import registry

    face_cache = stats_store = None
    if face_ref == DEMO:
        face, face_cache = _demo_face(DEMO_SIZE, say)
    else:
        name = Path(face_ref["path"]).name
        options = face_load_options(face_ref, name)
        say(0.05, f"loading {name}" + (f" with {Path(options['texture']).name}" if "texture" in options else ""))
        face = load_face(face_ref["path"], face_ref.get("landmarks"), **options)
        if face_ref.get("placement") is not None:  # placed by hand (dragged vertices)
            from app.engine.placement import placement_from_dict

            face = dataclasses.replace(face, placement=placement_from_dict(face_ref["placement"], source=name))
    say(0.35, "statistics")
    if stats_ref == DEMO:
        stats, stats_store = _demo_stats(DEMO_SIZE, say)
    else:
        stats = registry.get_entry(stats_ref)
    say(0.8, "preparing synthesis")
    coverage = vertex_coverage(face) if face.mesh is not None else None
    normal, tangent_u, tangent_v = (vertex_frames(face, coverage) if face.mesh is not None
                                    else (None, None, None))
    warm = synthesis.Synthesizer(face.normals[:64, :64], face.mask[:64, :64], stats, face.placement)
    warm.replace(strokes.Stroke(np.array([[0.5, 0.5, 0.5], [0.55, 0.5, 0.6]]), id="warm-up"))
    writes = []
    if face_cache is not None:
        writes.append(lambda: facemaps.save_facemaps(face, face_cache))
    if stats_store is not None:
        writes.append(lambda: stats_store.put(demo.DEMO_ENTRY, stats, overwrite=True))
    return Assets(face, stats, normal, tangent_u, tangent_v, face_ref, stats_ref, coverage), writes


def _quietly(write: Callable[[], None]) -> None:
    """A cache write that may fail (read-only home): the app works without it."""
    try:
        write()
    except OSError:
        pass


class Cancelled(Exception):
    """The work was cancelled (raised at the worker's next progress report)."""


class Job(QThread):
    """Runs `work(say)` in a thread, where `say(fraction, message)` reports progress and raises
    `Cancelled` after `cancel()`; then `done(result)`, `failed(message)` or `cancelled`."""

    progress = Signal(float, str)
    done = Signal(object)
    failed = Signal(str)
    cancelled = Signal()

    def __init__(self, work: Callable[[Callable[[float, str], None]], Any] | None = None,
                 parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.work = work
        self.is_cancelled = False

    def cancel(self) -> None:
        """Ask the work to stop at its next progress report."""
        self.is_cancelled = True

    def _say(self, fraction: float, message: str) -> None:
        if self.is_cancelled:
            raise Cancelled
        self.progress.emit(fraction, message)

    def run(self) -> None:
        try:
            result = self.work(self._say)
        except Cancelled:
            self.cancelled.emit()
            return
        except (OSError, ValueError, KeyError) as exc:
            self.failed.emit(str(exc.args[0] if isinstance(exc, KeyError) and exc.args else exc))
            return
        except Exception as exc:  # a bug: report it rather than leave a progress bar forever
            traceback.print_exc()
            self.failed.emit(f"{type(exc).__name__}: {exc}")
            return
        self.finish(result)

    def finish(self, result: Any) -> None:
        """Deliver the result of work that ran to its end."""
        self.done.emit(result)


class Loader(Job):
    """Runs `load_assets` in a thread; `progress(fraction, message)`, then `loaded`, `failed` or
    (after `cancel()`, at the next step boundary) `cancelled`; a late result is dropped."""

    loaded = Signal(object)

    def __init__(self, face_ref: Any = DEMO, stats_ref: str = DEMO, parent: QObject | None = None) -> None:
        super().__init__(lambda say: load_assets(face_ref, stats_ref, say), parent)
        self.face_ref = face_ref
        self.stats_ref = stats_ref

    def finish(self, result: tuple[Assets, list[Callable[[], None]]]) -> None:
        assets, cache_writes = result
        if self.is_cancelled:
            self.cancelled.emit()
        else:
            self.loaded.emit(assets)
        for write in cache_writes:
            _quietly(write)


def env_flag(name: str) -> bool:
    """Whether a test/automation environment variable is set to a true value."""
    return os.environ.get(name, "").strip().lower() in {"1", "true", "yes"}
