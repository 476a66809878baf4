"""``nvsaug synth basin|pillar --out DIR ...``"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def synth(
    scene: str = typer.Argument(..., help="basin | pillar"),
    out: Path = typer.Option(..., "--out", help="run folder to create"),
    seconds: float = typer.Option(20.0, help="length of the run (s)"),
    turbidity: str = typer.Option("clear", help="clear (fresh basin water) | sea (turbid)"),
    depth: float = typer.Option(None, help="mean camera depth as world z (e.g. -1.5, -3, -4); default -3"),
    seed: int = typer.Option(0, help="seed of all noise (the structure is the same for every seed)"),
    width: int = typer.Option(320, help="image width (px)"),
    height: int = typer.Option(240, help="image height (px)"),
    fps: float = typer.Option(10.0, help="camera rate (Hz)"),
    format: str = typer.Option("ros1", "--format", help="ros1 (.bag) | ros2 (sqlite3) | mcap | csv"),
    transients: bool = typer.Option(False, "--transients", help="fish, drifting particles and a tether in the "
                                    "frames (not in the ground truth): what the robust loss must ignore"),
    lever_arm: str = typer.Option("0,0,0", "--lever-arm", help="camera centre in the body frame x,y,z (m, FLU; the "
                                  "USBL locates the body origin); bags carry it in /tf_static"),
    overlay: bool = typer.Option(False, "--overlay", help="a burned-in clock (date/time text, top-left) and a "
                                 "fixed occluder (vehicle part, tether stub) in every frame, not in the ground "
                                 "truth: what nvsaug ingest's static-overlay mask must find"),
    lamp: Optional[float] = typer.Option(None, "--lamp", help="the ROV lamp's intensity (default: the scene's; 0 = "
                                         "lamps off, daylight only)"),
    pitch: Optional[float] = typer.Option(None, "--pitch", help="hold the camera at this nose-down pitch (degrees) "
                                          "at every depth, as an ROV flying level (default: aim at the structure)"),
    lens: str = typer.Option("none", "--lens", help="none | barrel | fisheye: frames with a real lens's distortion, "
                             "logged with a calibration that does not match (and camera_calibration.yaml)"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an --out made with other options"),
) -> None:
    """Write a synthetic underwater mapping run (bag or csv folder) plus its ground truth."""
    import json

    from nvsaug.synth import SynthConfig, is_complete, main

    conf = SynthConfig(scene=scene, seconds=seconds, turbidity=turbidity, depth=depth, seed=seed,
                       width=width, height=height, fps=fps, format=format, lever_arm=_xyz(lever_arm), lens=lens,
                       transients=transients, overlay=overlay, lamp=lamp, pitch_deg=pitch)
    skipped = is_complete(out, conf)
    path = main(conf, out, overwrite=overwrite)
    run = json.loads((path / "run.json").read_text())
    what = "already complete, skipped" if skipped else f"written in {run['elapsed_s']} s"
    typer.echo(f"{path}: {run['frames']} frames, {run['format']} log '{run['log']}', {what}")


def _xyz(text: str) -> tuple[float, float, float]:
    from nvsaug.errors import ConfigError

    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        v = ()
    if len(v) != 3:
        raise ConfigError(f"--lever-arm {text!r}: expected x,y,z in metres, e.g. 0.2,0,-0.05")
    return v


def register(app: typer.Typer) -> None:
    app.command("synth")(synth)
