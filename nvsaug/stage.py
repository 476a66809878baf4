"""The one stage runtime: fingerprint, skip finished work, build in staging, write the marker last.

A stage declares its config (a JSON-able dict) and its input paths. :func:`fingerprint` digests the
config plus the *content* of the inputs: a file by its sha256, a folder by a manifest of its files'
relative names, sizes and sha256 (names starting with ``.`` — markers, internal caches — are left out).

:func:`run` then applies one rule for every stage:

- ``OUT/`` holds a finished run (marker :data:`MARKER`) with the same fingerprint → return at once (a stage
  may give a ``check`` of its files: a finished run whose files were damaged by hand is rebuilt);
- ``OUT/`` is absent or empty → build;
- ``OUT/`` holds anything else → refuse, unless ``overwrite``, which rebuilds and replaces it.

A stage that builds in place (its own step cache or checkpoints are its resume: recon, train-pose) applies the
same rule through :func:`claim` and writes the same marker with :func:`mark` when it has finished.

The build goes to a staging folder beside ``OUT`` (``.OUT.stage/OUT``), the marker is written into it last,
and the folder is swapped in (:func:`swap_in`). A resumable stage keeps its staging folder across an
interrupted run with the same fingerprint, so its internal caches (render-views' per-image records)
survive; any other staging folder is cleared first.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from pathlib import Path
from typing import Callable, Iterable

from nvsaug.errors import DatasetError
from nvsaug.files import atomic_write_json, swap_in  # noqa: F401 (swap_in: part of the runtime)

MARKER = ".nvsaug-stage.json"
_digests: dict[tuple[str, int, int], str] = {}  # (path, size, mtime_ns) → sha256, within one process


class StageError(DatasetError):
    """An output folder that holds something else than this stage's finished run."""


def _file_sha256(p: Path) -> str:
    st = p.stat()
    key = (str(p.resolve()), st.st_size, st.st_mtime_ns)
    if key not in _digests:
        h = hashlib.sha256()
        with open(p, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
        _digests[key] = h.hexdigest()
    return _digests[key]


def manifest(path: Path | str) -> list[tuple[str, int, str]]:
    """``[(relative name, size, sha256)]`` of a file or of every non-hidden file under a folder."""
    path = Path(path)
    if path.is_file():  # a file by its content alone (its name is the caller's business)
        return [("", path.stat().st_size, _file_sha256(path))]
    if not path.is_dir():
        return []
    out = []
    for root, dirs, files in os.walk(path, followlinks=True):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        for name in sorted(files):
            if name.startswith("."):
                continue
            p = Path(root) / name
            out.append((p.relative_to(path).as_posix(), p.stat().st_size, _file_sha256(p)))
    return out


def digest(obj) -> str:
    """sha256 (hex) of a JSON-able object (sorted keys): the one digest of configs."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def input_digests(inputs: dict[str, Path | str | Iterable[Path | str] | None]) -> dict[str, str | None]:
    """Per input: the digest of its content manifest (a path, a list of paths, or None)."""
    parts = {}
    for key, val in sorted(inputs.items()):
        if val is None:
            parts[key] = None
        elif isinstance(val, (str, Path)):
            parts[key] = digest(manifest(val) if Path(val).exists() else "absent")
        else:
            parts[key] = digest([manifest(v) if Path(v).exists() else "absent" for v in val])
    return parts


def fingerprint(config: dict, inputs: dict[str, Path | str | Iterable[Path | str] | None]) -> str:
    """Digest of ``config`` and of the content of every input (a path, a list of paths, or None)."""
    return digest({"config": config, "inputs": input_digests(inputs)})


def read_marker(out: Path | str) -> dict | None:
    p = Path(out) / MARKER
    try:
        return json.loads(p.read_text()) if p.is_file() else None
    except (json.JSONDecodeError, OSError):
        return None


def is_finished(out: Path | str, fp: str) -> bool:
    m = read_marker(out)
    return m is not None and m.get("fingerprint") == fp




def staging_path(out: Path | str) -> Path:
    """``OUT/../.OUT.stage/OUT``: the build folder keeps OUT's name (datasets are named after their folder)."""
    out = Path(out)
    return out.parent / f".{out.name}.stage" / out.name


def mark(out: Path | str, name: str, fp: str, config: dict, inputs: dict, seconds: float | None = None) -> Path:
    """Write the marker of a finished run of stage ``name`` into ``out`` (the last file a stage writes)."""
    def show(v):
        return None if v is None else str(v) if isinstance(v, (str, Path)) else [str(x) for x in v]

    return atomic_write_json(Path(out) / MARKER, {
        "stage": name, "fingerprint": fp, "config": config, "inputs": {k: show(v) for k, v in inputs.items()},
        "input_digests": input_digests(inputs),
        "seconds": None if seconds is None else round(seconds, 3), "finished": time.time()})


def run(name: str, out: Path | str, config: dict, inputs: dict, build: Callable[[Path], object],
        overwrite: bool = False, resumable: bool = False, check: Callable[[Path], bool] | None = None) -> Path:
    """Run stage ``name`` into ``out`` under the one rule (module docstring); → ``out``.

    ``build(dst)`` writes the stage's results into ``dst`` (absent, or for a ``resumable`` stage the
    partial folder of an interrupted run with the same fingerprint). ``check(out)``, when given, says whether a
    finished run's files are intact; one that is not (a file deleted by hand) is rebuilt."""
    out = Path(out)
    fp = fingerprint(config, inputs)
    finished = is_finished(out, fp)
    if finished and (check is None or check(out)):
        return out
    if out.exists() and not (overwrite or finished) and (not out.is_dir() or any(out.iterdir())):
        refuse(out)
    stage_dir = staging_path(out)
    pending = stage_dir.parent / "pending.json"  # beside the build folder: the build sees only its own files
    keep = False
    if resumable and pending.is_file():
        try:
            keep = json.loads(pending.read_text()).get("fingerprint") == fp
        except (json.JSONDecodeError, OSError):
            keep = False
    if not keep:
        shutil.rmtree(stage_dir.parent, ignore_errors=True)
    stage_dir.parent.mkdir(parents=True, exist_ok=True)
    if resumable:
        atomic_write_json(pending, {"stage": name, "fingerprint": fp})
    t0 = time.time()
    try:
        build(stage_dir)
    except BaseException:
        # a resumable stage keeps its partial work for the next run; a build that wrote nothing leaves nothing
        if not resumable or not (stage_dir.is_dir() and any(stage_dir.iterdir())):
            shutil.rmtree(stage_dir.parent, ignore_errors=True)
        raise
    if not stage_dir.is_dir():
        raise StageError(stage_dir, f"stage {name} wrote no output folder")
    mark(stage_dir, name, fp, config, inputs, time.time() - t0)
    swap_in(stage_dir, out)
    shutil.rmtree(stage_dir.parent, ignore_errors=True)
    return out


def claim(out: Path | str, fp: str, overwrite: bool, partial: Callable[[Path], bool]) -> None:
    """The rule for a stage that builds in place (recon, train-pose: long jobs whose own cache or checkpoints
    are their resume): ``OUT`` may be used when it is absent or empty, holds this run (same ``fp``; its files
    are redone), holds an unfinished run of the stage (``partial(OUT)`` and no marker), or with ``overwrite``;
    anything else is refused. Call :func:`mark` when the run has finished."""
    out = Path(out)
    if overwrite or not out.exists() or (out.is_dir() and not any(out.iterdir())):
        return
    marker = read_marker(out)
    if marker is not None and marker.get("fingerprint") == fp:
        return
    if marker is None and partial(out):
        return
    refuse(out)


def refuse(out: Path | str, what: str | None = None):
    """Raise the one refusal of an output that holds something else (``what``; default: read from its marker)."""
    if what is None:
        marker = read_marker(out)
        what = (f"an earlier {marker.get('stage')} run with other inputs or options" if marker else
                "files that are not a finished nvsaug stage output")
    raise StageError(out, f"holds {what}; use a new --out or pass --overwrite to replace it")
