"""``nvsaug train-field``: train the nerfacto-like field on a RECON (or dataset) folder."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def train_field_cmd(
    recon: Path = typer.Argument(..., help="RECON folder from `nvsaug recon` (dataset/ + points3D.ply) or a dataset folder"),
    out: Path = typer.Option(..., "--out", help="FIELD output folder"),
    minutes: Optional[float] = typer.Option(None, "--minutes", help="train for this many minutes (wall time)"),
    iters: Optional[int] = typer.Option(None, "--iters", help="train for this many iterations (deterministic)"),
    preset_name: str = typer.Option("cpu-fast", "--preset", help="cpu-fast | cpu-quality | gpu"),
    resume: bool = typer.Option(False, "--resume", help="continue from the latest checkpoint in --out"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an --out trained from other inputs/options"),
    seed: int = typer.Option(0, "--seed"),
    device: str = typer.Option("auto", "--device", help="auto | cpu | cuda"),
    robust: Optional[bool] = typer.Option(None, "--robust/--no-robust", help="RobustNeRF loss (transient masking)"),
    water: Optional[bool] = typer.Option(None, "--water/--no-water", help="SeaThru-style water medium (default on underwater; --no-water: plain field)"),
    lamp: Optional[bool] = typer.Option(None, "--lamp/--no-lamp", help="model a lamp at the camera (nearer = "
                                        "brighter; default on, nvsaug.render.lamp)"),
    lamp_local: Optional[bool] = typer.Option(None, "--lamp-local/--no-lamp-local", help="a lamp share per surface "
                                              "point (a lamp-lit structure before a daylit seabed)"),
    lamp_share: Optional[float] = typer.Option(None, "--lamp-share", help="the lamp's share of the light at the "
                                               "start, 0–1 (default: estimated from the tracks' brightness "
                                               "against range, 0.02–0.5)"),
    exposure: Optional[bool] = typer.Option(None, "--exposure/--no-exposure", help="a per-frame gain on the "
                                            "whole pixel (camera auto-exposure, lamp drift; default on)"),
    exposure_colour: Optional[bool] = typer.Option(None, "--exposure-colour/--exposure-grey", help="per-channel "
                                                   "frame gains (white-balance drift) or one gain per frame"),
    appearance_dim: Optional[int] = typer.Option(None, "--appearance-dim", help="per-image appearance code size "
                                                 "(0 = none: frames differ by their exposure gain only)"),
    open_water_weight: Optional[float] = typer.Option(None, "--open-water-weight", help="with a water medium: cost of "
                                                      "object weight beyond the scene box (default 3e-4, 0 = off)"),
    depth_weight: Optional[float] = typer.Option(None, "--depth-weight", help="keypoint-depth prior weight (RECON "
                                                 "inputs; default 0.02, 0 = off)"),
    free_space_weight: Optional[float] = typer.Option(None, "--free-space-weight", help="free-space prior weight "
                                                      "(RECON inputs; default 0.05, 0 = off)"),
    distortion: Optional[float] = typer.Option(None, "--distortion", help="distortion-loss weight (mip-NeRF 360; "
                                               "0 = off, the default; 5e-4 sharpens depth but blurs haze)"),
    max_width: Optional[int] = typer.Option(None, "--max-width", help="train on images downscaled to this width"),
    threads: int = typer.Option(2, "--threads", help="CPU threads"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
) -> None:
    """Train a field; writes FIELD/{config.json, checkpoints/, field.pt, train_log.jsonl, eval.json}."""
    from nvsaug.render.config import preset
    from nvsaug.render.trainer import FINAL
    from nvsaug.render.trainer import run as train_field

    if minutes is not None and iters is not None:
        raise typer.BadParameter("give either --minutes or --iters, not both")
    if lamp_share is not None and not 0.0 < lamp_share < 1.0:
        raise typer.BadParameter(f"--lamp-share {lamp_share}: give a share between 0 and 1 (e.g. 0.3), or leave it out")
    conf = preset(preset_name, seed=seed, device=device, robust=robust, water_medium=water, distortion_weight=distortion,
                  lamp=lamp, lamp_local=lamp_local, lamp_share_init=lamp_share, exposure=exposure, exposure_colour=exposure_colour,
                  appearance_dim=appearance_dim, open_water_weight=open_water_weight, depth_weight=depth_weight, free_space_weight=free_space_weight,
                  image_max_width=max_width, threads=threads, minutes=minutes, max_iters=iters)
    final = train_field(conf, recon, out, resume=resume, overwrite=overwrite, progress=not quiet) / FINAL
    import json

    ev = out / "eval.json"
    if ev.is_file():
        d = json.loads(ev.read_text())
        typer.echo(f"field: {final}  step {d.get('step')}  held-out PSNR {d.get('eval_psnr', float('nan')):.2f} dB"
                   f"  SSIM {d.get('eval_ssim', float('nan')):.3f}")
        lp = d.get("lamp") or {}
        if lp.get("start_share") is not None:
            est = lp.get("track_estimate")
            typer.echo(f"lamp: started at share {lp['start_share']:.2f} ("
                       + (f"tracks' estimate {est['share']:.2f} from {est['tracks']} tracks" if est else "no estimate")
                       + f"), learned {', '.join(f'{x:.2f}' for x in lp['lamp_share'])} (R, G, B)")
    else:
        typer.echo(f"field: {final}")


def register(app: typer.Typer) -> None:
    app.command("train-field")(train_field_cmd)
