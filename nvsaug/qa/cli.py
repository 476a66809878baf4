"""``nvsaug qa``: the dataset QA report."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def qa(
    datasets: list[Path] = typer.Argument(..., help="dataset folder(s): camera and/or generated (kind nvs)"),
    out: Path = typer.Option(..., "--out", help="report folder: report.html, report.json, plots/"),
    recon: Optional[Path] = typer.Option(None, "--recon", help="RECON folder from `nvsaug recon`"),
    field: Optional[Path] = typer.Option(None, "--field", help="trained field (nvsaug.render.api.load_field)"),
    lpips_weights: Optional[Path] = typer.Option(None, "--lpips-weights",
                                                 help="LPIPS weights (torch state dict); none → not computed"),
    fidelity_frames: int = typer.Option(24, "--fidelity-frames", help="held-out real frames rendered"),
    fidelity_width: int = typer.Option(320, "--fidelity-width", help="render width for fidelity"),
    max_images: int = typer.Option(0, "--max-images", help="images per dataset for statistics (0 = all)"),
    embed: bool = typer.Option(False, "--embed/--no-embed", help="inline the PNGs in report.html (base64)"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an --out made from other inputs/options"),
) -> None:
    """Write a QA report of DATASET(s): coverage, registration, fidelity, image statistics, flags, verdict."""
    from rich.console import Console

    from nvsaug.qa.config import QAConfig
    from nvsaug.qa.report import run as main

    from nvsaug.dataset import DatasetError

    for d in datasets:
        if not (d / "dataset.json").is_file():
            raise DatasetError(d, "not a dataset folder (no dataset.json); give the folders of `nvsaug ingest` "
                               "or `render-views`")
    if lpips_weights is not None and not lpips_weights.is_file():
        raise DatasetError(lpips_weights, "--lpips-weights file not found; give a LPIPS state dict (.pth)")
    conf = QAConfig(fidelity_max_frames=fidelity_frames, fidelity_width=fidelity_width,
                    max_images_per_dataset=max_images, embed_images=embed,
                    lpips_weights=str(lpips_weights) if lpips_weights else None)
    html = main(conf, datasets, out, recon=recon, field=field, overwrite=overwrite) / "report.html"
    import json

    rep = json.loads((html.parent / "report.json").read_text())
    v = rep["verdict"]
    style = {"pass": "green", "warn": "yellow", "fail": "red"}.get(v["overall"], "white")
    Console().print(f"[{style}]verdict: {v['overall']}[/] — {v['summary']}")
    print(html)


def register(app: typer.Typer) -> None:
    app.command("qa")(qa)
