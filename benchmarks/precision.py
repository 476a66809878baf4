"""bf16 against fp32 MLPs at render time: the PSNR of the same views through the same field on both paths.

The field's inference path runs its MLPs in bf16 where the CPU has native bf16 (``auto``); ``NVSAUG_MLP_PRECISION``
forces either path on any CPU (a CPU without native bf16 emulates bf16: slow, but the same arithmetic). This script
renders ``--views`` images of a dataset (the field's own training frames, evenly spaced) at ``--width`` on both
paths and reports, per view, the PSNR of each path against the real frame and the bf16 − fp32 difference.
Target (bf16 stays the default where it is native): |mean ΔPSNR| ≤ 0.1 dB, and the worst view beside it.

Run:  ``.venv/bin/python benchmarks/precision.py FIELD DATASET [--views 8] [--width 160]``
Writes ``benchmarks/out/precision.json``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from nvsaug.dataset import read_dataset  # noqa: E402
from nvsaug.files import atomic_write_json  # noqa: E402
from nvsaug.geometry import pose_to_T  # noqa: E402
from nvsaug.metrics import psnr, resize  # noqa: E402
from nvsaug.render.api import load_field  # noqa: E402
from nvsaug.render.field import PRECISION_ENV  # noqa: E402


def render_at(renderer, T_wc, camera, precision: str) -> tuple[np.ndarray, float]:
    os.environ[PRECISION_ENV] = precision
    t0 = time.perf_counter()
    rgb = renderer.render(T_wc, camera).rgb
    return rgb, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("field", type=Path)
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--width", type=int, default=160)
    a = ap.parse_args(argv)
    renderer = load_field(a.field, device="cpu")
    ds = read_dataset(a.dataset)
    cam = ds.meta.camera
    cam_s = cam.scaled(a.width, int(round(cam.height * a.width / cam.width)))
    idx = np.linspace(0, len(ds.poses) - 1, min(a.views, len(ds.poses))).round().astype(int)
    rows = []
    for i in idx:
        name = ds.poses.images[i]
        T = pose_to_T(ds.poses.positions[i], ds.poses.quats[i])
        real = resize(ds.load_image(name), cam_s.width, cam_s.height)
        r32, t32 = render_at(renderer, T, cam_s, "fp32")
        r16, t16 = render_at(renderer, T, cam_s, "bf16")
        row = {"image": name, "psnr_fp32": psnr(r32, real), "psnr_bf16": psnr(r16, real),
               "psnr_bf16_vs_fp32": psnr(r16, r32), "s_fp32": t32, "s_bf16": t16}
        row["delta_db"] = row["psnr_bf16"] - row["psnr_fp32"]
        rows.append(row)
        print(f"{name}: fp32 {row['psnr_fp32']:.2f} dB, bf16 {row['psnr_bf16']:.2f} dB (Δ {row['delta_db']:+.3f}; "
              f"bf16 against fp32 {row['psnr_bf16_vs_fp32']:.1f} dB), {t32:.1f} s / {t16:.1f} s")
    os.environ.pop(PRECISION_ENV, None)
    d = np.array([r["delta_db"] for r in rows])
    res = {"field": str(a.field), "dataset": str(a.dataset), "width": cam_s.width, "height": cam_s.height,
           "views": rows, "mean_delta_db": float(d.mean()), "worst_abs_delta_db": float(np.abs(d).max()),
           "mean_psnr_fp32": float(np.mean([r["psnr_fp32"] for r in rows])),
           "mean_psnr_bf16": float(np.mean([r["psnr_bf16"] for r in rows])), "target_abs_mean_db": 0.1}
    res["meets_target"] = abs(res["mean_delta_db"]) <= 0.1
    print(f"mean Δ {res['mean_delta_db']:+.3f} dB, worst |Δ| {res['worst_abs_delta_db']:.3f} dB over {len(rows)} views "
          f"(fp32 {res['mean_psnr_fp32']:.2f} dB, bf16 {res['mean_psnr_bf16']:.2f} dB); target |mean Δ| ≤ 0.1 dB: "
          f"{'met' if res['meets_target'] else 'NOT met'}")
    out = ROOT / "benchmarks" / "out" / "precision.json"
    atomic_write_json(out, res)
    print(f"→ {out}")
    return res


if __name__ == "__main__":
    main()
