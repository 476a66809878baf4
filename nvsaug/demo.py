"""``make demo``: the whole pipeline on the built-in synthetic basin, as a user would type it.

synth → ingest → recon → train-field → render-views (new depths and standoffs) → merge → qa.
Every step calls a stage function hloc-style, ``run(conf, inputs…, out) -> out`` (each package's own: the
trainer's, render-views', merge's and qa's ``run``, and the synth / ingest / recon mains); each skips work it has already finished with the same inputs
(``nvsaug.stage``), so a rerun (or a run that was interrupted) resumes where it stopped. Defaults are sized for 2 CPU cores (≈10 minutes).
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable


@dataclass
class DemoConfig:
    scene: str = "basin"
    seconds: float = 30.0          # synthetic run length (10 Hz camera → 150 frames at 5 Hz after ingest)
    turbidity: str = "clear"
    field_minutes: float = 3.0     # wall-clock training budget of the field
    depth_offsets: str = "-0.5,0.5"
    standoff_offsets: str = "-0.5,0,0.5"
    views: int = 48                # views kept in the augmented set (D4-style): rendered until this many pass trust
    max_planned: int = 96          # the budget: poses planned (render-views --max-planned)
    min_trust: float = 0.5         # D4 keeps the renders with trust ≥ this (render-views --min-trust; 0 keeps all)
    size: int = 224                # pose-regressor input size
    fidelity_frames: int = 12      # QA: held-out real frames rendered
    fidelity_width: int = 160      # QA: their render width
    seed: int = 0


def steps(conf: DemoConfig, out: Path) -> list[tuple[str, Callable[[], Path]]]:
    """(title, thunk) per stage; each thunk calls the stage function ``main(conf, inputs…, out) -> out``."""
    from nvsaug.augment import merge
    from nvsaug.augment import render_views as views
    from nvsaug.augment.merge import MergeConfig
    from nvsaug.augment.render_views import RendererSpec, RenderViewsConfig
    from nvsaug.ingest import IngestConfig
    from nvsaug.ingest import main as ingest
    from nvsaug.posegen.cli import config_from_options
    from nvsaug.qa import report
    from nvsaug.qa.config import QAConfig
    from nvsaug.recon.pipeline import ReconConfig
    from nvsaug.recon.pipeline import main as recon_main
    from nvsaug.render import trainer
    from nvsaug.render.config import preset
    from nvsaug.synth import SynthConfig
    from nvsaug.synth import main as synth

    run, d1, recon, field = out / "run", out / "D1", out / "recon", out / "field"
    d4, train, qa = out / "D4", out / "train", out / "qa"
    posegen = config_from_options(depth_offsets=conf.depth_offsets, standoff_offsets=conf.standoff_offsets,
                                  count=max(conf.max_planned, conf.views), seed=conf.seed)
    field_conf = preset("cpu-fast", seed=conf.seed, minutes=conf.field_minutes, threads=2)
    # the demo owns its folder: a changed input replaces what depends on it (overwrite)
    return [
        ("synthetic mapping run", lambda: synth(SynthConfig(scene=conf.scene, seconds=conf.seconds,
                                                            turbidity=conf.turbidity, seed=conf.seed), run, overwrite=True)),
        ("ingest", lambda: ingest(IngestConfig(), run, d1, overwrite=True)),
        ("recon (SfM + USBL alignment)", lambda: recon_main(ReconConfig(), d1, recon, overwrite=True)),
        ("train the field", lambda: trainer.run(field_conf, recon, field, overwrite=True, progress=False)),
        ("render new views (D4)", lambda: views.run(
            RenderViewsConfig(width=conf.size, height=conf.size, min_trust=conf.min_trust, keep=conf.views,
                              order_seed=conf.seed, overwrite=True), d4, RendererSpec("field", str(field)),
            source=recon / "dataset", posegen=posegen, points=recon / "points3D.ply", progress=False)),
        ("merge real + generated", lambda: merge.run(MergeConfig(overwrite=True), [d1, d4], train)),
        ("QA report", lambda: report.run(QAConfig(fidelity_max_frames=conf.fidelity_frames,
                                                 fidelity_width=conf.fidelity_width), [d1, d4], qa,
                                        recon=recon, field=field, overwrite=True)),
    ]


def main(conf: DemoConfig, out: Path) -> Path:
    """Run every stage in order (a finished stage with unchanged inputs returns at once); → the QA report."""
    import torch  # noqa: F401 - torch and torchvision before any OpenGL import (see nvsaug/gl.py)
    import torchvision  # noqa: F401

    from nvsaug.errors import NvsaugError

    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    timings = []
    t_all = time.time()
    for title, step in steps(conf, out):
        print(f"\n=== {title}", flush=True)
        t0 = time.time()
        try:
            step()
        except NvsaugError as e:
            raise SystemExit(f"demo step '{title}' failed: {' '.join(str(e).split())}; fix it and rerun "
                             "`make demo` (finished steps are skipped)") from None
        timings.append((title, time.time() - t0))
    print("\n=== timings")
    for title, dt in timings:
        print(f"  {title:32s} {dt:7.1f} s")
    print(f"  {'total':32s} {time.time() - t_all:7.1f} s")
    report = out / "qa" / "report.html"
    print(f"\nQA report: {report.resolve()}")
    return report


def cli(argv: list[str] | None = None) -> None:
    d = DemoConfig()
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("demo_out"))
    for name, default in vars(d).items():
        p.add_argument("--" + name.replace("_", "-"), type=type(default), default=default)
    a = p.parse_args(argv)
    conf = DemoConfig(**{k: getattr(a, k) for k in vars(d)})
    main(conf, a.out)


if __name__ == "__main__":
    cli()
