"""Dataset commands: ``validate``, ``export``, ``import-transforms``."""

from __future__ import annotations

from pathlib import Path

import typer


def validate(dataset: Path = typer.Argument(..., help="dataset folder (dataset.json, images/, poses.csv)")) -> None:
    """Validate a dataset and print its summary."""
    from rich.console import Console
    from rich.table import Table

    from nvsaug.dataset import read_dataset

    ds = read_dataset(dataset)
    p = ds.poses.positions
    t = Table(title=f"dataset {ds.meta.name} ({ds.meta.kind})")
    t.add_column("field")
    t.add_column("value")
    cam = ds.meta.camera
    t.add_row("images", str(len(ds.poses)))
    t.add_row("camera", f"{cam.width}x{cam.height} fx={cam.fx:.1f} fy={cam.fy:.1f} cx={cam.cx:.1f} cy={cam.cy:.1f}")
    t.add_row("world frame", ds.meta.world_frame)
    if len(ds.poses):
        span = (ds.poses.t_ns.max() - ds.poses.t_ns.min()) / 1e9
        t.add_row("time span", f"{span:.1f} s")
        for k, axis in enumerate("xyz"):
            t.add_row(f"{axis} range", f"{p[:, k].min():.2f} … {p[:, k].max():.2f} m")
    for which in ("train", "val", "test"):
        sp = ds.root / "splits" / f"{which}.txt"
        if sp.is_file():
            t.add_row(f"split {which}", str(len(ds.split(which))))
    Console().print(t)


def export(
    dataset: Path = typer.Argument(..., help="dataset folder"),
    format: str = typer.Option(..., "--format", help="cambridge | nerfstudio"),
    out: Path = typer.Option(None, "--out", help="output folder; default: DATASET_<format> beside the dataset"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an OUT made from another dataset or format"),
) -> None:
    """Export a dataset as Cambridge Landmarks text files or a nerfstudio transforms.json (one folder whose
    image paths point at the dataset's images)."""
    from nvsaug.exports import main

    folder = main(dataset, format, out, overwrite=overwrite)
    for p in sorted(folder.iterdir()):
        if not p.name.startswith("."):
            typer.echo(p)


def import_transforms_cmd(
    transforms_json: Path = typer.Argument(..., help="nerfstudio / instant-ngp transforms.json"),
    out: Path = typer.Option(..., "--out", help="dataset folder to write"),
    copy: bool = typer.Option(False, "--copy", help="copy images instead of symlinking them"),
    overwrite: bool = typer.Option(False, "--overwrite"),
) -> None:
    """Import a transforms.json (frames whose image is missing are skipped and counted)."""
    from nvsaug.exports import import_transforms

    ds, missing = import_transforms(transforms_json, out, copy_images=copy, overwrite=overwrite)
    typer.echo(f"{out}: {len(ds.poses)} frames imported, {missing} skipped (image file missing)")


def register(app: typer.Typer) -> None:
    app.command("validate")(validate)
    app.command("export")(export)
    app.command("import-transforms")(import_transforms_cmd)
