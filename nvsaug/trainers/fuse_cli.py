"""``nvsaug fuse``: EKF fusion of the pose regressor with compass and altimeter (see nvsaug.trainers.fuse)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def fuse_cmd(
    model: Path = typer.Argument(..., help="model folder (or model.pt) from `nvsaug train-pose`"),
    dataset: str = typer.Argument(..., help="dataset PATH or PATH:SPLIT; frames are filtered in t_ns order"),
    out: Path = typer.Option(..., "--out", help="output folder FUSED/"),
    mc_samples: int = typer.Option(100, "--mc-samples", help="MC-dropout samples per image (0: fixed noise)"),
    compass_std: float = typer.Option(1.0, "--compass-std", help="compass 1σ per axis (deg)"),
    altimeter_std: float = typer.Option(0.05, "--altimeter-std", help="altimeter 1σ (m)"),
    no_compass: bool = typer.Option(False, "--no-compass", help="do not use the compass"),
    no_altimeter: bool = typer.Option(False, "--no-altimeter", help="do not use the altimeter"),
    seabed_z: Optional[float] = typer.Option(None, "--seabed-z", help="world z of the seabed (m); default: "
                                             "sensors.csv seabed_z or dataset.json provenance"),
    tune: Optional[str] = typer.Option(None, "--tune", help="validation set PATH[:SPLIT]: grid-search the "
                                       "process noise there first"),
    accel_psd: Optional[float] = typer.Option(None, "--accel-psd", help="white acceleration PSD (m/s²)²·s"),
    ang_accel_psd: Optional[float] = typer.Option(None, "--ang-accel-psd", help="white angular acceleration "
                                                  "PSD (rad/s²)²·s"),
    gate_prob: float = typer.Option(0.999, "--gate-prob", help="χ² gate probability (1 disables the gate)"),
    d: Optional[float] = typer.Option(None, "--d", help="d of L = L_p + d·L_θ (m); default: the model's"),
    device: str = typer.Option("auto", "--device", help="auto | cpu | cuda | ..."),
    batch_size: int = typer.Option(32, "--batch-size"),
    time_baseline: bool = typer.Option(False, "--time-baseline", help="also time the plain prediction "
                                       "(eval-pose) and report fuse/eval-pose per frame"),
    timing_repeats: int = typer.Option(3, "--timing-repeats", help="with --time-baseline: best of N timings"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace a FUSED/ made from other inputs/options"),
) -> None:
    """Fuse MODEL's predictions on DATASET with compass and altimeter (EKF) into FUSED/."""
    from rich.console import Console

    from nvsaug.trainers.fuse import FuseConfig, main, with_overrides

    conf = FuseConfig(mc_samples=mc_samples, compass_std_deg=compass_std, altimeter_std_m=altimeter_std,
                      use_compass=not no_compass, use_altimeter=not no_altimeter, seabed_z=seabed_z, d_m=d,
                      device=device, batch_size=batch_size, time_baseline=time_baseline,
                      timing_repeats=timing_repeats)
    conf = with_overrides(conf, accel_psd=accel_psd, ang_accel_psd=ang_accel_psd, gate_prob=gate_prob)
    out_dir = main(conf, model, dataset, out, tune=tune, overwrite=overwrite)
    import json

    m = json.loads((out_dir / "metrics.json").read_text())
    con = Console()
    for k in ("raw", "fused"):
        r = m[k]
        con.print(f"{k:>6}: median {r['median_pos_err_m']:.3f} m  {r['median_ang_err_deg']:.2f}°  "
                  f"L {r['L_m']:.3f} m   (mean {r['mean_pos_err_m']:.3f} m, p95 {r['p95_pos_err_m']:.3f} m)")
    t = m["timing"]
    con.print(f"gated {m['gated_count']}; predict {1e3 * t['predict_mc_s_per_image']:.2f} ms/frame "
              f"(MC {t['mc_samples']}), filter {1e3 * t['filter_s_per_frame']:.3f} ms/frame → {out_dir}")
    if "baseline" in t:
        con.print(f"fuse / eval-pose per frame: {t['baseline']['fuse_over_eval_pose']:.2f}×")


def register(app: typer.Typer) -> None:
    app.command("fuse")(fuse_cmd)
