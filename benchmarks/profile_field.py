"""Where one training step and one render of the default field spend their time, by component.

Training: a ``Trainer`` on a RECON (default: ``benchmarks/field.py``'s clear basin recon, built if missing) with the
default field (``--preset``: water medium, lamp, exposure, priors), ``--warmup`` steps, ``--timed-steps`` timed
without the profiler, then ``--steps`` steps under ``torch.profiler``. Each component is a ``record_function`` range
put around its function here (the library is not changed): the occupancy-grid update, batch sampling, the coarse
pass, resampling, the field's forward (encoding + density MLP + colour MLP), the hash-grid encoding (wherever it is
called: the coarse pass calls it too), the density MLP where it runs alone (the coarse pass, the occupancy update,
renders), the forward of the training's blocked MLPs (density + colour, :mod:`nvsaug.render.blocked_mlp`; their
backward is in ``backward``), the composite (medium, exposure) with the lamp and the training's C++ water composite
inside it, the losses (robust, depth, free space, open water), ``backward`` and the Adam step; then the torch ops with
the most self time. Ranges nest, so shares do not add up. Renders: ``--renders`` views at ``--size``² through
``FieldRenderer.render`` and the per-image trust, timed the same way.

Prints the tables (ms per step and share; fine and coarse samples/s; steps/s; views/s at the size) and writes
``benchmarks/out/profile_field.json``.

Usage: ``python benchmarks/profile_field.py [--recon DIR] [--field FIELD] [--steps 20] [--renders 4] [--size 224]``
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

OUT = Path(__file__).resolve().parent / "out"

#: (label, module, attribute): the functions timed as components (the wrapper is a profiler range around the call)
COMPONENTS = (
    ("occupancy grid update", "nvsaug.render.sampler", "OccupancyGrid.update"),
    ("batch sampling", "nvsaug.render.trainer", "Trainer.sample_batch"),
    ("keypoint rays", "nvsaug.render.trainer", "Trainer.sample_depth_rays"),
    ("coarse pass", "nvsaug.render.renderer", "coarse_pass"),
    ("resample", "nvsaug.render.renderer", "resample"),
    ("field forward (encoding + MLPs)", "nvsaug.render.field", "Field.forward"),
    ("hash-grid encoding", "nvsaug.render.field", "Field.encode"),
    ("density MLP (alone)", "nvsaug.render.field", "Field.density_out"),
    ("blocked MLPs forward (training)", "nvsaug.render.field", "blocked_mlps"),
    ("composite (medium, lamp)", "nvsaug.render.renderer", "composite"),
    ("lamp", "nvsaug.render.lamp", "Lamp.light"),
    ("water composite kernel (training)", "nvsaug.render.composite_train", "water_composite"),
    ("robust loss", "nvsaug.render.losses", "RobustLoss.forward"),
    ("keypoint depth loss", "nvsaug.render.trainer", "keypoint_depth_loss"),
    ("free-space loss", "nvsaug.render.trainer", "free_space_loss"),
    ("open-water term", "nvsaug.render.trainer", "beyond_box_weight"),
    ("Adam step", "torch.optim.adam", "Adam.step"),
    ("trust", "nvsaug.render.trust", "view_trust"),
)


def _wrap(label: str, fn):
    import torch

    def inner(*a, **k):
        with torch.profiler.record_function(f"nvsaug::{label}"):
            return fn(*a, **k)

    inner.__wrapped__ = fn
    return inner


def instrument() -> list[str]:
    """Put a profiler range around every component that exists here; returns the labels instrumented."""
    import importlib

    done = []
    for label, mod_name, attr in COMPONENTS:
        mod = importlib.import_module(mod_name)
        owner, name = (mod, attr) if "." not in attr else (getattr(mod, attr.split(".")[0], None), attr.split(".")[1])
        if owner is None or not hasattr(owner, name):
            continue
        setattr(owner, name, _wrap(label, getattr(owner, name)))
        done.append(label)
    return done


def _ranges(prof, n: int) -> dict[str, float]:
    """ms per step (or per render) of each ``nvsaug::`` range and each top-level backward op, from the profile."""
    out: dict[str, float] = {}
    for ev in prof.key_averages():
        if ev.key.startswith("nvsaug::"):
            out[ev.key[8:]] = ev.cpu_time_total / 1e3 / n
    return out


def _top_ops(prof, n: int, top: int = 10) -> dict[str, float]:
    """The ``top`` torch ops by self time (ms per step), forward and backward together."""
    ops = [ev for ev in prof.key_averages() if not ev.key.startswith(("nvsaug::", "ProfilerStep"))]
    ops = sorted(ops, key=lambda e: -e.self_cpu_time_total)[:top]
    return {ev.key: ev.self_cpu_time_total / 1e3 / n for ev in ops}


def time_steps(tr, n: int) -> dict:
    """``n`` training steps without the profiler: ms per step (mean, median, fastest tenth) and samples/s."""
    import numpy as np

    ms, fine, coarse = [], 0, 0
    for _ in range(n):
        t0 = time.perf_counter()
        rec = tr.train_step()
        ms.append(1e3 * (time.perf_counter() - t0))
        fine += rec["n_fine"]
        coarse += rec["n_coarse"]
    wall = sum(ms) / 1e3
    return {"steps": n, "ms_mean": float(np.mean(ms)), "ms_median": float(np.median(ms)),
            "ms_p10": float(np.percentile(ms, 10)), "fine_samples_per_s": fine / wall,
            "coarse_samples_per_s": coarse / wall, "samples_per_s": (fine + coarse) / wall}


def profile_training(recon: Path, preset_name: str, steps: int, warmup: int, train_dtype: str = "auto",
                     timed: int = 0) -> dict:
    import torch

    from nvsaug.render.config import preset
    from nvsaug.render.trainer import Trainer, load_data

    conf = preset(preset_name, max_iters=warmup + steps, train_dtype=train_dtype)
    device = torch.device("cpu")
    data = load_data(recon, conf, device)
    tr = Trainer(conf, data, device)
    for _ in range(warmup):
        tr.train_step()
    plain = time_steps(tr, timed) if timed > 0 else None
    fine = coarse = 0
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        t0 = time.perf_counter()
        for _ in range(steps):
            with torch.profiler.record_function("nvsaug::step"):
                rec = _step_with_ranges(tr)
            fine += rec["n_fine"]
            coarse += rec["n_coarse"]
        wall = time.perf_counter() - t0
    ranges = _ranges(prof, steps)
    return {"steps": steps, "warmup": warmup, "wall_s": wall, "ms_per_step": 1e3 * wall / steps,
            "steps_per_s": steps / wall, "fine_per_step": fine / steps, "coarse_per_step": coarse / steps,
            "fine_samples_per_s": fine / wall, "coarse_samples_per_s": coarse / wall,
            "samples_per_s": (fine + coarse) / wall, "ranges_ms": ranges, "top_ops_ms": _top_ops(prof, steps),
            "preset": preset_name, "train_dtype": train_dtype, "max_resolution": tr.conf.max_resolution,
            "unprofiled": plain}


def _step_with_ranges(tr) -> dict:
    """``Trainer.train_step`` with its backward inside a profiler range (the backward is one call there)."""
    import torch

    orig = torch.Tensor.backward

    def backward(self, *a, **k):
        with torch.profiler.record_function("nvsaug::backward"):
            return orig(self, *a, **k)

    torch.Tensor.backward = backward
    try:
        return tr.train_step()
    finally:
        torch.Tensor.backward = orig


def profile_renders(field_dir: Path, n: int, size: int) -> dict:
    import numpy as np
    import torch

    from nvsaug.render.api import load_field

    r = load_field(field_dir, device="cpu")
    r.training_views()                                   # built once per render-views run: not per view
    cam = r.camera.scaled(size, size)
    poses = np.asarray(r.train_poses)[np.linspace(0, len(r.train_poses) - 1, n).round().astype(int)]
    r.render(poses[0], cam)                              # warm-up
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        t0 = time.perf_counter()
        for T in poses:
            with torch.profiler.record_function("nvsaug::render"):
                out = r.render(T, cam)
            r.trust(T, cam, out)
        wall = time.perf_counter() - t0
    return {"views": n, "size": size, "wall_s": wall, "views_per_s": n / wall, "ranges_ms": _ranges(prof, n)}


def _default_recon() -> Path:
    import field

    rec, _ = field.scene_recon("moved-basin", 2, False)
    return rec


def print_table(res: dict) -> None:
    t = res["training"]
    print(f"\ntraining: {t['ms_per_step']:.1f} ms/step ({t['steps_per_s']:.2f} steps/s), fine {t['fine_per_step']:.0f} "
          f"+ coarse {t['coarse_per_step']:.0f} samples/step: {t['fine_samples_per_s'] / 1e3:.0f} K fine + "
          f"{t['coarse_samples_per_s'] / 1e3:.0f} K coarse = {t['samples_per_s'] / 1e3:.0f} K samples/s")
    u = t.get("unprofiled")
    if u:
        print(f"without the profiler, {u['steps']} steps: {u['ms_mean']:.1f} ms/step mean, {u['ms_median']:.1f} "
              f"median, {u['ms_p10']:.1f} fastest tenth; {u['fine_samples_per_s'] / 1e3:.0f} K fine + "
              f"{u['coarse_samples_per_s'] / 1e3:.0f} K coarse = {u['samples_per_s'] / 1e3:.0f} K samples/s")
    print("\n| component | ms / step | share |\n|---|---|---|")
    for k, v in sorted(t["ranges_ms"].items(), key=lambda kv: -kv[1]):
        print(f"| {k} | {v:.1f} | {100 * v / t['ms_per_step']:.0f} % |")
    print("\ntop ops by self time (ms / step, forward and backward): " + ", ".join(
        f"{k} {v:.1f}" for k, v in t["top_ops_ms"].items()))
    r = res.get("render")
    if r:
        print(f"\nrender + trust at {r['size']}²: {1e3 * r['wall_s'] / r['views']:.0f} ms/view "
              f"({r['views_per_s']:.2f} views/s; the 4,193-view D4: {4193 / r['views_per_s'] / 60:.0f} min)")
        for k, v in sorted(r["ranges_ms"].items(), key=lambda kv: -kv[1]):
            print(f"  {k}: {v:.0f} ms/view")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recon", type=Path, default=None)
    ap.add_argument("--field", type=Path, default=None, help="a trained field to profile renders with (default: "
                    "train one for --field-iters steps on the recon into benchmarks/out/profile_field_cache)")
    ap.add_argument("--field-iters", type=int, default=300)
    ap.add_argument("--preset", default="cpu-fast")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=300, help="steps before the profile: past the occupancy grid's "
                    "warm-up (FieldConfig.grid_warmup_steps, all cells updated every 8 steps), so the sample counts "
                    "and the grid's cost are those of the rest of a run")
    ap.add_argument("--timed-steps", type=int, default=40, help="steps timed without the profiler before the "
                    "profile (its ranges slow a step)")
    ap.add_argument("--renders", type=int, default=4)
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--train-dtype", default="auto", help="FieldConfig.train_dtype: auto | float32 | bfloat16")
    a = ap.parse_args()
    import torch

    from nvsaug.files import atomic_write_json

    torch.set_num_threads(a.threads)
    recon = a.recon or _default_recon()
    labels = instrument()
    res = {"recon": str(recon), "threads": a.threads, "instrumented": labels, "cpu_count": os.cpu_count(),
           "loadavg_start": os.getloadavg()}
    res["training"] = profile_training(recon, a.preset, a.steps, a.warmup, a.train_dtype, a.timed_steps)
    fld = a.field
    if fld is None and a.renders > 0:
        from nvsaug.render.api import train_field
        from nvsaug.render.config import preset

        fld = OUT / "profile_field_cache" / "field"
        with contextlib.redirect_stdout(sys.stderr):
            train_field(preset(a.preset, max_iters=a.field_iters, threads=a.threads), recon, fld, progress=False)
    if a.renders > 0:
        res["render"] = profile_renders(fld, a.renders, a.size)
    res["loadavg_end"] = os.getloadavg()
    print_table(res)
    path = atomic_write_json(OUT / "profile_field.json", res)
    print(f"\n→ {path}")


if __name__ == "__main__":
    main()
