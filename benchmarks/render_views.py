"""render-views throughput: images/s at 224×224, serial vs local worker processes vs Ray local actors.

A timed subset of new poses is rendered in each mode; the time for the paper's 4,193-image D4 is
extrapolated as ``startup + (4193 − k) / (images/s after the k-th view)``: k = the workers, whose first views carry
their start (the field, trust's training-view depth maps), and startup = the wall time up to the k-th view (from the
views' record times). Target: the D4 in under 20 minutes (≥ 3.5 images/s). ``auto`` (render-views' default) runs one
process per core only when each gets ``AUTO_VIEWS_PER_WORKER`` (64) views: give ``--subset`` ≥ 128 on 2 cores.

    PYOPENGL_PLATFORM=osmesa .venv/bin/python benchmarks/render_views.py [--field FIELD] [--subset 8]

Without ``--field`` a cpu-fast field is trained for ``--iters`` steps on nvsaug.render's toy basin.
Prints a table and writes benchmarks/out/render_views.json.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from nvsaug.augment.render_views import RendererSpec, RenderViewsConfig, main  # noqa: E402
from nvsaug.dataset import Poses, read_dataset, write_poses_csv  # noqa: E402

D4_IMAGES = 4193
TARGET_MIN = 20.0


def build_field(root: Path, iters: int) -> tuple[Path, Path]:
    from nvsaug.render.api import preset, train_field
    from tests.toys.toyscene import write_toy_dataset

    ds = write_toy_dataset(root / "toy", n=24, width=64, height=48)
    train_field(preset("cpu-fast", max_iters=iters, checkpoint_every=10**6, eval_every=10**6), ds,
                root / "field", progress=False)
    return ds, root / "field"


def subset_poses(ds: Path, n: int, out: Path) -> Path:
    src = read_dataset(ds).poses
    idx = np.arange(n) % len(src)
    pos = src.positions[idx] * 0.9 + np.array([0.0, 0.0, -0.05])
    write_poses_csv(out, Poses([f"{i:06d}.png" for i in range(n)], np.zeros(n, np.int64), pos, src.quats[idx]))
    return out


def run_mode(name: str, conf: RenderViewsConfig, field: Path, poses: Path, work: Path) -> dict:
    import resource

    out = work / name
    t0 = time.time()
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    main(conf, out, RendererSpec("field", str(field)), poses_csv=poses, progress=False)
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    wall = time.time() - t0
    cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    rep = json.loads((out / ".render_views" / "report.json").read_text())
    n = rep["rendered_now"]
    # steady state: each worker's first view carries its start (field, trust's depth maps), so the rate counts the
    # views after the k-th record (k = workers) and the start is the wall time up to it
    done = sorted(p.stat().st_mtime for p in (out / ".render_views" / "done").glob("*.json"))
    k = max(1, len(rep["workers"]))
    if len(done) < k + 2:
        raise SystemExit(f"{name}: {len(done)} views rendered; --subset must exceed the workers + 1")
    rate = (len(done) - k) / max(done[-1] - done[k - 1], 1e-9)
    startup = max(done[k - 1] - t0, 0.0)
    d4_s = startup + (D4_IMAGES - k) / rate
    row = {"mode": name, "fine_samples": conf.fine_samples or "field", "images": n, "wall_s": wall,
           "render_s": rep["seconds_render"], "startup_s": startup, "images_per_s": rate,
           "images_per_s_whole_run": rep["images_per_s"], "d4_minutes": d4_s / 60.0, "workers": len(rep["workers"]),
           "meets_target": d4_s / 60.0 < TARGET_MIN}
    if name.startswith("serial"):  # in-process: CPU time is the work, whatever else shares the cores
        row["cpu_s_per_image"] = cpu / max(n, 1)
        row["d4_minutes_idle_2core_estimate"] = D4_IMAGES * cpu / max(n, 1) / 2 / 60.0
    return row


def main_cli() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--field", type=Path, default=None)
    ap.add_argument("--dataset", type=Path, default=None, help="poses source (default: the toy dataset)")
    ap.add_argument("--iters", type=int, default=200)
    ap.add_argument("--subset", type=int, default=8)
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--modes", default="auto,serial,serial-k,workers,ray",
                    help="auto (render-views' default: one process per core for a long CPU run; a subset below "
                         "AUTO_VIEWS_PER_WORKER per core runs serial) | serial (one process on all cores) | serial-k "
                         "(the field's training samples per ray instead of render-views' default 16) | workers | ray")
    args = ap.parse_args()

    work = Path(tempfile.mkdtemp(prefix="bench_rv_"))
    tmp_ray = tempfile.mkdtemp(prefix="rv", dir="/tmp")
    os.environ["NVSAUG_RAY_TMPDIR"] = tmp_ray
    try:
        t0 = time.time()
        if args.field is None:
            ds, field = build_field(work, args.iters)
        else:
            field, ds = args.field, args.dataset
            if ds is None:
                ap.error("--field needs --dataset (the poses to vary)")
        t_field = time.time() - t0
        poses = subset_poses(ds, args.subset, work / "poses.csv")
        base = dict(width=args.size, height=args.size)
        modes = {"auto": RenderViewsConfig(**base),                          # render-views' default (workers 0)
                 "serial": RenderViewsConfig(**base, workers=1),
                 "serial-k": RenderViewsConfig(**base, workers=1, fine_samples=None),  # the field's samples per ray
                 "workers": RenderViewsConfig(**base, workers=args.workers, batch=1),
                 "ray": RenderViewsConfig(**base, ray="local", workers=args.workers, batch=1)}
        rows = [run_mode(m, modes[m], field, poses, work) for m in args.modes.split(",")]
    finally:
        shutil.rmtree(work, ignore_errors=True)
        shutil.rmtree(tmp_ray, ignore_errors=True)

    load = os.getloadavg()
    print(f"render-views, {args.size}x{args.size}, subset of {args.subset} poses, {os.cpu_count()} CPUs, "
          f"load average {load[0]:.1f} (field {'given' if args.field else f'trained {args.iters} it in {t_field:.0f} s'})")
    hdr = f"{'mode':8s} {'samples':>7s} {'workers':>7s} {'img/s':>8s} {'startup s':>9s} {'D4 (4193) min':>14s} {f'< {TARGET_MIN:g} min':>8s}"
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        print(f"{r['mode']:8s} {str(r['fine_samples']):>7s} {r['workers']:7d} {r['images_per_s']:8.3f} {r['startup_s']:9.1f} "
              f"{r['d4_minutes']:14.1f} {str(r['meets_target']):>8s}")
    out = Path(__file__).resolve().parent / "out" / "render_views.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"size": args.size, "subset": args.subset, "cpus": os.cpu_count(),
                               "load_average": load, "field_iters": None if args.field else args.iters,
                               "d4_images": D4_IMAGES, "target_minutes": TARGET_MIN, "rows": rows}, indent=2))
    for r in rows:
        if "cpu_s_per_image" in r:
            print(f"{r['mode']}: {r['cpu_s_per_image']:.2f} CPU-s per image → D4 on 2 idle cores ≈ "
                  f"{r['d4_minutes_idle_2core_estimate']:.0f} min (CPU time / 2)")
    print(f"wrote {out}")


if __name__ == "__main__":
    main_cli()
