"""Batch work on Dask: `wrinkles batch extract` and `wrinkles batch apply` (issue 9).

Many example scans → one statistics library, and one stroke set with one statistics entry
(or recipe) → many faces. Each face is one Dask task that calls the same engine functions as
the single commands (`load_face`, `extract_statistics`, `put_entry`, `apply_strokes`), so a
batch result equals the single command's. By default the work runs on a local
`dask.distributed` cluster (processes, one thread each, `NUMBA_CACHE_DIR` passed on); with
`scheduler=ADDRESS` on an existing cluster whose workers can import this package and see
the same files.

Results land atomically: a face's outputs are written into a temporary folder beside its
final folder and renamed into place; library writes are atomic in the store. A failed face
is reported and the others go on; a face whose folder has a `report.json` (or a model whose
entry exists) is finished and skipped when the batch is run again. Dask is the optional
extra `batch`; without it the commands fail when called, with a message saying how to
install it. The task functions themselves import no Dask, so workers need only the engine.
"""

from __future__ import annotations

import contextlib
import dataclasses
import glob
import logging
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

from stats_library.atomic import file_sha256, fsync_dir

BATCH_EXTRA_MESSAGE = "wrinkles batch needs the 'batch' extra: pip install 'wrinkle-studio[batch]'"
TEMP_MARK = ".batch-"
"""Temporary output folders are `OUT/.<face stem>.batch-XXXX`, renamed to `OUT/<face stem>`."""


class BatchError(ValueError):
    """A batch that cannot start (bad arguments, no Dask, no scheduler); one-line message."""


@dataclasses.dataclass
class Outcome:
    """What became of one input file: `done`, `skipped` (finished before) or `failed`."""

    source: str
    status: str
    message: str = ""
    seconds: float = 0.0
    output: str = ""

    def line(self) -> str:
        """One line for the terminal, naming the file."""
        name = Path(self.source).name
        if self.status == "failed":
            return self.message if name in self.message else f"{self.source}: {self.message}"
        if self.status == "skipped":
            return f"skip {name}: finished already ({self.output})"
        return f"done {name} → {self.output} ({self.seconds:.2f} s)"


@dataclasses.dataclass
class Summary:
    """All outcomes of a batch and its wall time."""

    command: str
    outcomes: list[Outcome]
    seconds: float

    def count(self, status: str) -> int:
        return sum(o.status == status for o in self.outcomes)

    @property
    def failed(self) -> list[Outcome]:
        return [o for o in self.outcomes if o.status == "failed"]

    def line(self) -> str:
        """`batch apply: 3 done, 1 skipped, 1 failed in 12.3 s (0.24 faces/s)`."""
        done = self.count("done")
        rate = f" ({done / self.seconds:.2f}/s)" if done and self.seconds > 0 else ""
        return (f"batch {self.command}: {done} done, {self.count('skipped')} skipped, {len(self.failed)} failed "
                f"in {self.seconds:.1f} s{rate}")


# ---- the tasks (run on the workers; no Dask imports) ------------------------------------------

EXPECTED_ERRORS: tuple[type[BaseException], ...] = (ValueError, OSError, KeyError)

_STATS_CACHE: dict[str, Any] = {}


def _failure(source: str, exc: BaseException, start: float) -> Outcome:
    message = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
    return Outcome(source, "failed", str(message), time.perf_counter() - start)


def _statistics(spec: tuple[str, Any]):
    """The statistics of a batch on this worker: an entry URI or a recipe, read once per process."""
    from stats_library import operators
    from stats_library.registry import get_entry

    kind, value = spec
    key = repr(spec)
    if key not in _STATS_CACHE:
        _STATS_CACHE.clear()
        _STATS_CACHE[key] = get_entry(value) if kind == "entry" else operators.evaluate(value)
    return _STATS_CACHE[key]


def extract_task(job: dict[str, Any]) -> Outcome:
    """Statistics of one example file stored as entry `job["entry"]` (as `wrinkles extract`)."""
    from app.engine import profiles
    from app.engine.faces import load_face
    from stats_library.atomic import file_source
    from stats_library.registry import put_entry

    start = time.perf_counter()
    source = job["source"]
    try:
        face = load_face(source, job["landmarks"], **job["load"])
        stats = profiles.extract_statistics(
            face.normals, face.mask, face.placement, source=file_source(source),
            description=f"extracted from {Path(source).name}", extra_params=face.params)
        put_entry(job["entry"], stats)
    except EXPECTED_ERRORS as exc:
        return _failure(source, exc, start)
    note = " (approximate: from a photo)" if face.approximate else ""
    return Outcome(source, "done", f"{int(stats.lines.sum())} traced lines{note}", time.perf_counter() - start,
                   job["entry"])


def apply_task(job: dict[str, Any]) -> Outcome:
    """One face through `pipeline.apply_strokes`, written into a temporary folder beside
    `job["output"]` and renamed into place (as `wrinkles apply`)."""
    from app.engine.faces import load_face
    from app.engine.pipeline import apply_strokes
    from app.engine.strokes import load_stroke_set

    start = time.perf_counter()
    source = job["source"]
    final = Path(job["output"])
    tmp: Path | None = None
    try:
        stats = _statistics(job["stats"])
        stroke_set = load_stroke_set(job["strokes"])
        face = load_face(source, job["landmarks"], size=job["size"], flip_green=job["flip_green"])
        inputs = {"face": {"file": source, "sha256": file_sha256(source)},
                  "strokes": {"file": job["strokes"], "sha256": job["strokes_sha256"]},
                  "statistics": job["stats_label"]}
        tmp = final.with_name(f".{final.name}{TEMP_MARK}{os.urandom(6).hex()}")
        tmp.mkdir()
        apply_strokes(face, stats, stroke_set, tmp, inputs=inputs, **job["options"])
        _move_into_place(tmp, final)
    except EXPECTED_ERRORS as exc:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        return _failure(source, exc, start)
    return Outcome(source, "done", "", time.perf_counter() - start, str(final))


def _move_into_place(tmp: Path, final: Path) -> None:
    """Rename the finished folder `tmp` to `final`; an unfinished `final` (no report.json, e.g.
    from an older tool) is moved aside first and removed after."""
    old = None
    if final.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{final.name}{TEMP_MARK}old-", dir=final.parent))
        os.replace(final, old / final.name)
    os.replace(tmp, final)
    fsync_dir(final.parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


# ---- the client side ----------------------------------------------------------------------------


def require_dask():
    """The `distributed` module, or a `BatchError` saying how to install the extra."""
    try:
        import distributed
    except ImportError:
        raise BatchError(BATCH_EXTRA_MESSAGE) from None
    return distributed


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator[Any]:
    """A `distributed.Client`: on the scheduler at `scheduler`, else on a local cluster of
    `workers` processes (default: the CPU count) with one thread each; the workers get this
    process's `NUMBA_CACHE_DIR` (so compiled kernels are shared) and one Numba thread."""
    distributed = require_dask()
    if scheduler:
        try:
            client = distributed.Client(scheduler, timeout="20s")
        except (OSError, ValueError) as exc:
            raise BatchError(f"cannot reach the Dask scheduler at {scheduler} ({exc})") from None
        with client:
            yield client
        return
    import app.engine  # noqa: F401  (chooses NUMBA_CACHE_DIR when unset)

    if workers is not None and workers < 1:
        raise BatchError(f"--workers must be at least 1, not {workers}")
    env = {"NUMBA_NUM_THREADS": "1"}
    if os.environ.get("NUMBA_CACHE_DIR"):
        env["NUMBA_CACHE_DIR"] = os.environ["NUMBA_CACHE_DIR"]
    with distributed.LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                                  dashboard_address=None, silence_logs=logging.ERROR, env=env) as cluster, \
            distributed.Client(cluster) as client:
        yield client


def run_jobs(command: str, jobs: Sequence[dict[str, Any]], task: Callable[[dict[str, Any]], Outcome],
             settled: Iterable[Outcome] = (), *, client=None, scheduler: str | None = None,
             workers: int | None = None, on_outcome: Callable[[Outcome], None] | None = None) -> Summary:
    """Run `task` on every job on Dask (`client`, else `dask_client(scheduler, workers)`) and
    collect the outcomes as they finish, after the `settled` ones (skipped, or refused before
    any work); a task that raised or whose workers kept dying counts as a failed file, and the
    others go on."""
    distributed = require_dask()
    start = time.perf_counter()
    report = on_outcome or (lambda outcome: None)
    outcomes = list(settled)
    for outcome in outcomes:
        report(outcome)
    if jobs:
        if client is not None:
            session = contextlib.nullcontext(client)
        else:
            session = dask_client(scheduler, min(workers or os.cpu_count() or 1, len(jobs)))
        with session as active:
            futures = {active.submit(task, job, pure=False, key=f"{command}-{Path(job['source']).name}-"
                                     f"{os.urandom(4).hex()}"): job for job in jobs}
            for future in distributed.as_completed(futures):
                job = futures[future]
                try:
                    outcome = future.result()
                except Exception as exc:  # a worker died too often, or an unexpected bug: report, go on
                    outcome = Outcome(job["source"], "failed", f"{type(exc).__name__}: {exc}")
                outcomes.append(outcome)
                report(outcome)
    return Summary(command, outcomes, time.perf_counter() - start)


def _stems(paths: Sequence[str | os.PathLike]) -> list[tuple[str, str]]:
    """(absolute path, stem) of every input; two inputs with one stem are refused."""
    seen: dict[str, str] = {}
    out = []
    for p in paths:
        path = str(Path(p).resolve())
        stem = Path(p).stem
        if stem in seen:
            raise BatchError(f"{p}: same name '{stem}' as {seen[stem]}; outputs are named by file stem")
        seen[stem] = str(p)
        out.append((path, stem))
    return out


def landmarks_for(model: str, landmarks_dir: str | os.PathLike | None, default: str | None) -> str | None:
    """The landmarks of `model`: `DIR/<stem>.json` or `DIR/<stem>.landmarks.json` with a
    landmarks folder (required there), else `<stem>.landmarks.json` beside the model, else
    `default` (one `--landmarks` file for all, e.g. scans in one UV layout)."""
    path = Path(model)
    if landmarks_dir is not None:
        folder = Path(landmarks_dir)
        for name in (f"{path.stem}.json", f"{path.stem}.landmarks.json"):
            if (folder / name).is_file():
                return str((folder / name).resolve())
        raise FileNotFoundError(f"{model}: no landmarks in {folder} (expected {path.stem}.json or "
                                f"{path.stem}.landmarks.json)")
    beside = path.with_name(f"{path.stem}.landmarks.json")
    if beside.is_file():
        return str(beside.resolve())
    return None if default is None else str(Path(default).resolve())


def absolute_store(uri: str) -> str:
    """A store URI with a built-in store's path made absolute, so workers with another current
    folder find the same library; plugin schemes are left as given."""
    from stats_library.registry import BUILTIN_STORES, parse_store_uri

    scheme, location = parse_store_uri(uri)
    if scheme in BUILTIN_STORES:
        location = str(Path(location).resolve()) + ("/" if location.endswith("/") else "")
    return f"{scheme}:{location}"


def batch_extract(models: Sequence[str | os.PathLike], store: str, *, landmarks_dir: str | None = None,
                  landmarks: str | None = None, load_options: dict[str, Any] | None = None, **run) -> Summary:
    """Statistics of every model stored in `store` as the entry named by its file stem; models
    whose entry exists are skipped. `load_options` are `load_face`'s keywords (size, default
    as `wrinkles extract`: `pipeline.extraction_size`; displacement, photo, ...); `run` goes to
    `run_jobs` (client, scheduler, workers, on_outcome)."""
    from app.engine.pipeline import extraction_size
    from stats_library.registry import open_store
    from stats_library.stores.hdf5 import check_entry_name

    require_dask()
    store = absolute_store(store)
    existing = set(open_store(store).list())
    jobs, settled = [], []
    for path, stem in _stems(models):
        entry = f"{store}#{stem}"
        if stem in existing:
            settled.append(Outcome(path, "skipped", output=entry))
            continue
        try:
            check_entry_name(stem)
            if not Path(path).is_file():
                raise FileNotFoundError(f"{path}: no such file")
            marks = landmarks_for(path, landmarks_dir, landmarks)
        except EXPECTED_ERRORS as exc:
            settled.append(_failure(path, exc, time.perf_counter()))
            continue
        load = {"size": None, **(load_options or {})}
        load["size"] = extraction_size(path, load["size"])
        jobs.append({"source": path, "entry": entry, "landmarks": marks, "load": load})
    return run_jobs("extract", jobs, extract_task, settled, **run)


def batch_apply(faces: Sequence[str | os.PathLike], strokes: str | os.PathLike, out_dir: str | os.PathLike, *,
                stats: str | None = None, recipe: str | os.PathLike | None = None, size: int | None = None,
                landmarks_dir: str | None = None, flip_green: bool = False,
                options: dict[str, Any] | None = None, **run) -> Summary:
    """One stroke set with one statistics entry (`stats`, STORE#NAME) or `recipe` (JSON file)
    on every face; each face's outputs in `out_dir/<face stem>/`. Faces whose folder has a
    `report.json` are skipped. `options` are `apply_strokes`' keywords (mode, gain, ...);
    `run` goes to `run_jobs`. The statistics and strokes are checked here before any work."""
    from app.engine.strokes import load_stroke_set
    from stats_library import operators, recipes
    from stats_library.registry import get_entry, split_entry_uri

    require_dask()
    if (stats is None) == (recipe is None):
        raise BatchError("give either --stats STORE#NAME or --recipe R.json")
    if stats is not None:
        store, name = split_entry_uri(stats)
        spec: tuple[str, Any] = ("entry", f"{absolute_store(store)}#{name}")
        get_entry(spec[1])
        label = stats
    else:
        spec = ("recipe", recipes.load_recipe(recipe))
        operators.evaluate(spec[1])
        label = f"recipe {recipe}"
    load_stroke_set(strokes)
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    common = {"stats": spec, "stats_label": label, "strokes": str(Path(strokes).resolve()),
              "strokes_sha256": file_sha256(strokes), "size": size, "flip_green": flip_green,
              "options": dict(options or {})}
    jobs, settled = [], []
    for path, stem in _stems(faces):
        final = out / stem
        if (final / "report.json").is_file():
            settled.append(Outcome(path, "skipped", output=str(final)))
            continue
        try:
            if not Path(path).is_file():
                raise FileNotFoundError(f"{path}: no such file")
            marks = landmarks_for(path, landmarks_dir, None)
        except EXPECTED_ERRORS as exc:
            settled.append(_failure(path, exc, time.perf_counter()))
            continue
        jobs.append({**common, "source": path, "output": str(final), "landmarks": marks})
    try:
        return run_jobs("apply", jobs, apply_task, settled, **run)
    finally:
        _remove_leftovers(out, [Path(job["output"]).name for job in jobs])


def _remove_leftovers(out: Path, stems: Sequence[str]) -> None:
    """Remove temporary folders of this batch's faces left by workers killed mid-face."""
    for stem in stems:
        for leftover in out.glob(f".{glob.escape(stem)}{TEMP_MARK}*"):
            shutil.rmtree(leftover, ignore_errors=True)
