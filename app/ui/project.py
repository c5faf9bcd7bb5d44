"""Project files (`*.wrinkles`, JSON) and the crash-recovery file.

A project names its face (`"demo"` or `{"path", "landmarks", "size", "photo", "texture",
"displacement", "uv", "flip_v", "flip_u", "flip_green", "placement"}`, all but "path" optional: the
options of `facemaps.load_face` (landmarks a file or inline), kept as written; relative paths are
relative to the project's folder; see `loader.face_load_options`) and statistics entry (`"demo"` or `STORE#NAME`), and
holds the template placement, the stroke set (SPEC §12 format) and the session settings. Saves
are atomic. The recovery file is the same format, written after every edit to the user data
folder and removed on a clean exit.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from PySide6.QtCore import QStandardPaths

from app.engine.strokes import StrokeError, StrokeSet
from app.ui.loader import face_load_options
from stats_library.atomic import atomic_write_text

PROJECT_FORMAT = "wrinkle-project"
PROJECT_VERSION = 1
PROJECT_SUFFIX = ".wrinkles"
RECOVERY_NAME = "recovery.wrinkles"


class ProjectError(ValueError):
    """A project file is unreadable or malformed; the message names the file and the problem."""


def project_dict(session, settings: dict[str, Any]) -> dict[str, Any]:
    """The project document of a session."""
    from app.engine.placement import placement_to_dict

    return {"format": PROJECT_FORMAT, "version": PROJECT_VERSION,
            "face": session.assets.face_ref, "statistics": session.assets.stats_ref,
            "placement": placement_to_dict(session.placement),
            "strokes": session.stroke_set().to_dict(),
            "settings": {"gain": session.synth.gain, **settings}}


def save_project(path: str | Path, document: dict[str, Any]) -> None:
    """Write a project atomically (a failed save leaves the old file intact)."""
    atomic_write_text(path, json.dumps(document, indent=1))


def read_project(path: str | Path) -> tuple[dict[str, Any], StrokeSet]:
    """Read and check a project; returns the document and its stroke set."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ProjectError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ProjectError(f"{path}: not a valid project file ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != PROJECT_FORMAT:
        raise ProjectError(f"{path}: not a Wrinkle Studio project (\"format\" must be \"{PROJECT_FORMAT}\")")
    version = doc.get("version")
    if not isinstance(version, int) or version > PROJECT_VERSION:
        raise ProjectError(f"{path}: project version {version!r} is not one this program reads ({PROJECT_VERSION})")
    face = doc.get("face")
    if face != "demo" and not (isinstance(face, dict) and isinstance(face.get("path"), str)):
        raise ProjectError(f"{path}: \"face\" must be \"demo\" or an object with a \"path\"")
    if face != "demo":
        try:
            face_load_options(face, str(path))
        except ValueError as exc:
            raise ProjectError(str(exc)) from None
        doc["face"] = _beside(face, path.parent)
    if not isinstance(doc.get("statistics"), str):
        raise ProjectError(f"{path}: \"statistics\" must be \"demo\" or STORE#NAME")
    if not isinstance(doc.get("settings", {}), dict):
        raise ProjectError(f"{path}: \"settings\" must be an object")
    try:
        strokes = StrokeSet.from_dict(doc.get("strokes"), f"{path}: strokes")
        for stroke in strokes.strokes:
            stroke.validate(f"{path}: stroke")
    except StrokeError as exc:
        raise ProjectError(str(exc)) from None
    return doc, strokes


def _beside(face: dict[str, Any], folder: Path) -> dict[str, Any]:
    """Relative face, landmarks and texture paths are relative to the project's folder."""
    out = dict(face)
    for key in ("path", "landmarks", "texture"):
        if isinstance(out.get(key), str) and not Path(out[key]).expanduser().is_absolute():
            out[key] = str(folder / out[key])
    return out


def data_dir() -> Path:
    """The user data folder of the app (created on demand)."""
    path = Path(QStandardPaths.writableLocation(QStandardPaths.StandardLocation.AppDataLocation) or
                Path.home() / ".local" / "share" / "wrinkle-studio")
    path.mkdir(parents=True, exist_ok=True)
    return path


def recovery_path() -> Path:
    return data_dir() / RECOVERY_NAME
