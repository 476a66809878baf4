"""Shared helpers of the command-per-step benchmarks (``benchmarks/pose.py``, ``benchmarks/paper.py``).

- :class:`Runner` runs one ``nvsaug`` command per step and caches it: a step whose marker
  (``CACHE/done/<name>.json``) holds the same argument list and whose outputs exist is skipped; other
  arguments delete the step's outputs and redo it. Steps run as subprocesses (``python -m nvsaug.cli``,
  torch on ``threads`` threads), or in this interpreter (``inprocess=True``: no 5–12 s torch start-up per
  step, which dominates a smoke test; stdout/stderr, C libraries included, go to the step's log). The runner
  is thread-safe, so independent subprocess steps may run from a thread pool.
- :func:`linked_dataset` writes a dataset that shares another's images (hard links) with a chosen subset of
  rows, other poses (e.g. the run's true camera poses) and splits; :func:`truth_dataset` is the test-set case.
- :func:`read_json`, :func:`count`, :func:`pick_metrics`, :func:`code_state`: small readers.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shlex
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")


class StepFailed(RuntimeError):
    pass


class Runner:
    """Runs ``nvsaug`` steps; a step whose marker holds the same arguments is skipped (module doc)."""

    def __init__(self, cache: Path, threads: int, inprocess: bool = False):
        self.cache = Path(cache)
        self.threads = int(threads)
        self.inprocess = bool(inprocess)
        self.env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
        self.logs = self.cache / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.timings: dict[str, dict] = {}
        self._lock = threading.Lock()

    def say(self, text: str) -> None:
        with self._lock:
            print(text, flush=True)

    def cached(self, name: str, argv: list[str], outputs: list[Path], key=None) -> float | None:
        """Seconds of the earlier run when ``name`` is done with ``argv`` (and ``key``: e.g. digests of inputs
        whose path stays while their content changes); else clears its outputs and returns None."""
        marker = self.cache / "done" / f"{name}.json"
        if not marker.is_file():
            return None
        saved = json.loads(marker.read_text())
        if saved.get("args") == argv and saved.get("key") == key and all(Path(p).exists() for p in outputs):
            return float(saved["seconds"])
        for p in outputs:  # other arguments: start this step afresh
            if Path(p).is_dir():
                shutil.rmtree(p)
            elif Path(p).exists():
                Path(p).unlink()
        marker.unlink()
        return None

    def run(self, name: str, args: list, outputs: list[Path], key=None) -> float:
        """Run step ``name`` (``nvsaug ARGS``) unless cached (:meth:`cached`); returns its seconds."""
        argv = [str(a) for a in args]
        prev = self.cached(name, argv, outputs, key)
        if prev is not None:
            self.say(f"  [cached] {name:34s} ({prev:6.1f} s when run)")
            with self._lock:
                self.timings[name] = {"seconds": prev, "cached": True}
            return prev
        log = self.logs / f"{name}.log"
        self.say(f"  [run]    {name:34s} nvsaug {shlex.join(argv)}")
        t0 = time.perf_counter()
        rc = self._call_inprocess(argv, log) if self.inprocess else self._call_subprocess(argv, log)
        dt = time.perf_counter() - t0
        if rc != 0:
            tail = "".join(log.read_text(errors="replace").splitlines(keepends=True)[-15:])
            raise StepFailed(f"step {name} failed (exit {rc}, {dt:.0f} s); log {log}:\n{tail}")
        self.say(f"  [done]   {name:34s} {dt:6.1f} s")
        marker = self.cache / "done" / f"{name}.json"
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.write_text(json.dumps({"args": argv, "key": key, "seconds": dt}))
        with self._lock:
            self.timings[name] = {"seconds": dt, "cached": False}
        return dt

    def _call_subprocess(self, argv: list[str], log: Path) -> int:
        with open(log, "w") as fh:
            return subprocess.call([sys.executable, "-m", "nvsaug.cli", *argv], stdout=fh,
                                   stderr=subprocess.STDOUT, env=self.env, cwd=ROOT)

    def _call_inprocess(self, argv: list[str], log: Path) -> int:
        """The typer app in this interpreter, file descriptors 1 and 2 redirected to ``log``."""
        import torch
        import typer

        from nvsaug.cli import app

        threads = torch.get_num_threads()
        sys.stdout.flush()
        sys.stderr.flush()
        saved = os.dup(1), os.dup(2)
        rc = 0
        with open(log, "w") as fh:
            os.dup2(fh.fileno(), 1)
            os.dup2(fh.fileno(), 2)
            try:
                with contextlib.redirect_stdout(fh), contextlib.redirect_stderr(fh):
                    try:
                        res = app(args=argv, prog_name="nvsaug", standalone_mode=False)
                        rc = res if isinstance(res, int) else 0
                    except typer.Exit as e:
                        rc = int(getattr(e, "exit_code", 1) or 0)
                    except SystemExit as e:
                        rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
                    except Exception as e:  # noqa: BLE001 - reported as a failed step with its log
                        print(f"{type(e).__name__}: {e}", file=fh)
                        rc = 1
                    fh.flush()
            finally:
                os.dup2(saved[0], 1)
                os.dup2(saved[1], 2)
                os.close(saved[0])
                os.close(saved[1])
                torch.set_num_threads(threads)  # commands set their own thread count
        return rc


def linked_dataset(ds_dir: Path, out: Path, images: list[str] | None = None, poses_csv: Path | None = None,
                   splits: dict[str, list[str]] | None = None, stage: str = "benchmark-subset",
                   poses=None) -> Path:
    """A dataset at ``out`` sharing ``ds_dir``'s images (hard links, copies across file systems).

    ``images``: the rows kept (default all, in ``ds_dir``'s order); ``poses_csv``: take each kept image's
    pose from this CSV instead (e.g. ``gt_camera_poses.csv``: the truth), or from ``poses`` (a ``Poses``, by
    image name); ``splits``: written as
    ``splits/{train,val,test}.txt``. ``sensors.csv`` is copied when present. Returns ``out`` (kept as is
    when its ``dataset.json`` exists).
    """
    from nvsaug.dataset import read_dataset, read_poses_csv, write_dataset_files, write_splits
    from nvsaug.files import staging_dir

    if (out / "dataset.json").is_file():
        return out
    ds = read_dataset(ds_dir)
    names = list(ds.poses.images) if images is None else list(images)
    src = poses if poses is not None else read_poses_csv(poses_csv) if poses_csv is not None else ds.poses
    idx = src.index()
    poses = src.subset([idx[n] for n in names])
    meta = ds.meta
    meta.name = out.name
    meta.provenance = {**meta.provenance, "stage": stage, "images_from": str(ds_dir),
                       **({"poses_from": str(poses_csv)} if poses_csv is not None else {})}
    with staging_dir(out) as tmp:
        (tmp / "images").mkdir()
        for n in names:
            (tmp / "images" / n).parent.mkdir(parents=True, exist_ok=True)
            try:
                os.link(ds.image_path(n), tmp / "images" / n)
            except OSError:
                shutil.copyfile(ds.image_path(n), tmp / "images" / n)
        if ds.sensors_path().is_file():
            shutil.copyfile(ds.sensors_path(), tmp / "sensors.csv")
        if splits:
            write_splits(tmp, splits)
        write_dataset_files(tmp, meta, poses)
    return out


def truth_dataset(ds_dir: Path, run_dir: Path, out: Path, splits: dict[str, list[str]] | None = None) -> Path:
    """Copy of an ingested dataset whose poses are the run's true camera poses (images hard-linked,
    sensors.csv copied): the test set, so errors are measured against the truth, not ingest's estimate."""
    return linked_dataset(ds_dir, out, poses_csv=run_dir / "gt_camera_poses.csv", splits=splits,
                          stage="benchmark-truth")


def file_digest(p: Path) -> str | None:
    """sha256 of a file (None when missing)."""
    try:
        return hashlib.sha256(Path(p).read_bytes()).hexdigest()
    except OSError:
        return None


def dataset_digest(ds: Path) -> dict:
    """Digests of a dataset's ``poses.csv``, split files and images: its content as a step key (the images
    count: a view re-rendered under the same name and pose is another input)."""
    from nvsaug.stage import digest, manifest

    ds = Path(ds)
    return {"poses": file_digest(ds / "poses.csv"), "images": digest(manifest(ds / "images")),
            **{f"split_{w}": file_digest(ds / "splits" / f"{w}.txt") for w in ("train", "val", "test")}}


def count(ds: Path) -> int:
    return int(json.loads((ds / "dataset.json").read_text())["count"])


def read_json(p: Path):
    try:
        return json.loads(Path(p).read_text())
    except (OSError, json.JSONDecodeError):
        return None


def pick_metrics(m: dict) -> dict:
    """The columns of an eval-pose / fuse metrics block that the tables show."""
    return {"median_L_p_m": m["median_pos_err_m"], "median_L_theta_deg": m["median_ang_err_deg"], "L_m": m["L_m"],
            "mean_L_m": m["mean_L_m"]}


def code_state() -> dict:
    """Commit and a digest of the uncommitted diff (the tree is shared with other work in progress)."""

    def git(*args: str) -> str:
        try:
            return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=30).stdout
        except (OSError, subprocess.SubprocessError):
            return ""
    return {"commit": git("rev-parse", "HEAD").strip(), "dirty": git("status", "--short").split("\n")[:40],
            "diff_sha256": hashlib.sha256(git("diff").encode()).hexdigest()}


def add_config_options(p, conf) -> None:
    """One ``--name`` option per field of the dataclass ``conf`` (``None`` = keep the config's value; booleans get
    ``--x/--no-x``; ``field_minutes``/``field_iters``/``pitch`` are float/int even where their default is ``None``)."""
    import argparse
    from dataclasses import asdict

    for k, v in asdict(conf).items():
        typ = {"field_minutes": float, "field_iters": int, "pitch": float}.get(k, type(v))
        if typ is bool:
            p.add_argument("--" + k.replace("_", "-"), action=argparse.BooleanOptionalAction, default=None)
        else:
            p.add_argument("--" + k.replace("_", "-"), type=typ, default=None)


def apply_overrides(a, conf):
    """Set the options given on the command line (parsed ``a``) on ``conf``; ``--field-iters`` alone clears
    ``field_minutes``. Returns the names overridden."""
    from dataclasses import asdict

    over = {k: getattr(a, k) for k in asdict(conf) if getattr(a, k) is not None}
    if "field_iters" in over and "field_minutes" not in over:
        conf.field_minutes = None
    for k, v in over.items():
        setattr(conf, k, v)
    return over
