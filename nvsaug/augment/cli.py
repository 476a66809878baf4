"""Commands ``render-views``, ``merge`` and ``split``."""

from __future__ import annotations

from pathlib import Path

import typer

from nvsaug.posegen.cli import OPT


def render_views(
    out: Path = typer.Option(..., "--out", help="dataset folder to write (kind nvs); rerun to resume"),
    field: Path = typer.Option(None, "--field", help="trained field folder (nvsaug train-field)"),
    mesh: Path = typer.Option(None, "--mesh", help="render a coloured mesh instead of a field (synthetic GT)"),
    from_: Path = typer.Option(None, "--from", help="source dataset: generate poses with the posegen options"),
    poses: Path = typer.Option(None, "--poses", help="poses CSV (x,y,z,qw,qx,qy,qz; image, t_ns optional)"),
    source: Path = typer.Option(None, "--source", help="with --poses: dataset giving camera, T_body_camera "
                                "and provenance (needed with --mesh)"),
    width: int = typer.Option(224, "--width"),
    height: int = typer.Option(224, "--height"),
    min_confidence: float = typer.Option(0.0, "--min-confidence", help="renders below are dropped or flagged"),
    min_trust: float = typer.Option(0.0, "--min-trust", help="renders whose trust (0-1: how much of the view the "
                                    "training views confirm, with pixels as fine as the render's) is below are "
                                    "dropped or flagged. At 0.5, 97-100 % of the kept views were >= 20 dB against "
                                    "true renders, and 78-100 % of the >= 20 dB views were kept, on the paper "
                                    "benchmark's D4 sets (672 renders at 96x96) and on views moved +-0.75 m at the "
                                    "frames' own size (benchmarks/trust_grid.py, docs/results.md)"),
    low_confidence: str = typer.Option("drop", "--low-confidence", help="drop | flag"),
    workers: int = typer.Option(0, "--workers", help="local worker processes (or Ray actors with --ray); 0: one "
                                "per core for a field on the CPU with >= 64 views each, else 1"),
    ray: str = typer.Option(None, "--ray", help="auto | local | ADDRESS: shard over Ray actors"),
    batch: int = typer.Option(4, "--batch", help="poses per task"),
    device: str = typer.Option("auto", "--device", help="field device: auto | cpu | cuda"),
    appearance: int = typer.Option(None, "--appearance", help="appearance embedding index (default: mean)"),
    fine_samples: int = typer.Option(16, "--fine-samples", help="field: samples per ray (0 = the field's "
                                     "training value)"),
    coarse_stride: int = typer.Option(0, "--coarse-stride", help="field: one coarse ray per s×s pixels "
                                      "(0 = auto: 2 from 128 px up)"),
    supersample: int = typer.Option(1, "--supersample", help="render s×s rays per pixel and average them "
                                    "(anti-aliasing, s² the render time)"),
    overwrite: bool = typer.Option(False, "--overwrite", help="discard an OUT made with other arguments"),
    points: Path = typer.Option(None, "--points", help="posegen structure: recon points3D.ply "
                                "(default: the field's depth, or the --mesh)"),
    structure_mesh: Path = typer.Option(None, "--structure-mesh", help="posegen structure: a mesh file"),
    depth_offsets: str = OPT["depth_offsets"], standoff_offsets: str = OPT["standoff_offsets"],
    standoff_scales: str = OPT["standoff_scales"], mode: str = OPT["mode"], per_pose: int = OPT["per_pose"],
    count: int = OPT["count"], seed: int = OPT["seed"], stride: int = OPT["stride"],
    clearance: float = OPT["clearance"], max_unmapped: float = OPT["max_unmapped"],
    max_range: float = OPT["max_range"], seabed_z: float = OPT["seabed_z"], surface_z: float = OPT["surface_z"],
    min_altitude: float = OPT["min_altitude"],
    voxel: float = OPT["voxel"], orientation: str = OPT["orientation"], rotation_deg: float = OPT["rotation_deg"],
    max_planned: int = typer.Option(None, "--max-planned", help="with --from: plan up to this many poses and render "
                                    "them in a seeded random order until --count views pass --min-trust / "
                                    "--min-confidence (the count asked is the count kept, within this budget)"),
) -> None:
    """Render world poses through a field into a D4/D7-style dataset (kind nvs) with depth, accumulation
    and per-image confidence. Resumable; local workers or Ray."""

    from nvsaug.augment.render_views import RendererSpec, RenderViewsConfig
    from nvsaug.posegen.cli import config_from_options
    from nvsaug.augment.render_views import run

    if (field is None) == (mesh is None):
        raise typer.BadParameter("give exactly one renderer: --field FIELD or --mesh MESH")
    if (from_ is None) == (poses is None):
        raise typer.BadParameter("give exactly one of --from DATASET (posegen) or --poses POSES.csv")
    if max_planned is not None and (from_ is None or count is None):
        raise typer.BadParameter("--max-planned needs --from DATASET and --count (the views to keep)")
    conf = RenderViewsConfig(width=width, height=height, min_confidence=min_confidence, min_trust=min_trust,
                             low_confidence=low_confidence, appearance=appearance, workers=workers, ray=ray,
                             batch=batch, device=device, overwrite=overwrite,
                             fine_samples=fine_samples or None, coarse_stride=coarse_stride or None,
                             keep=count if max_planned is not None else None, order_seed=seed,
                             supersample=supersample)
    spec = RendererSpec("field", str(field), device) if field is not None else RendererSpec("mesh", str(mesh))
    pg = None
    if from_ is not None:
        pg = config_from_options(
            depth_offsets=depth_offsets, standoff_offsets=standoff_offsets, standoff_scales=standoff_scales,
            mode=mode, per_pose=per_pose, count=max_planned if max_planned is not None else count, seed=seed,
            stride=stride, clearance=clearance,
            max_unmapped=max_unmapped, max_range=max_range, seabed_z=seabed_z, surface_z=surface_z,
            min_altitude=min_altitude, orientation=orientation, rotation_deg=rotation_deg)
    path = run(conf, out, spec, poses_csv=poses, source=from_ or source, posegen=pg,
               points=points if from_ is not None else None,
               structure_mesh=structure_mesh if from_ is not None else None, voxel=voxel)
    typer.echo(render_summary(path, min_trust, min_confidence))


def render_summary(path: Path, min_trust: float, min_confidence: float) -> str:
    """One line: views written, wanted and passing, rendered of planned, by depth offset, and why the rest went."""
    import json

    c = json.loads((path / "dataset.json").read_text())["provenance"]["counts"]
    line = (f"{path}: {c['written']} images ({c['dropped_low_confidence']} dropped, {c['flagged_low_confidence']} "
            f"flagged below trust {min_trust:g} / confidence {min_confidence:g}; {c.get('rendered', c['planned'])} "
            f"rendered of {c['planned']} planned)")
    if c.get("wanted"):
        short = c["passed"] < c["wanted"]
        line += (f"; {c['passed']} of {c['wanted']} wanted passed" +
                 (" — the plan is spent: raise --max-planned, lower --min-trust or train the field longer"
                  if short else ""))
    if c.get("by_depth_offset"):
        line += "; passed / rendered by depth offset: " + ", ".join(
            f"{k} m {v['passed']}/{v['rendered']}" for k, v in c["by_depth_offset"].items())
    return line


def merge_cmd(
    datasets: list[Path] = typer.Argument(..., help="datasets to merge, e.g. D1 D2 D4"),
    out: Path = typer.Option(..., "--out", help="merged dataset folder"),
    link: str = typer.Option("hardlink", "--link", help="hardlink | copy | symlink"),
    allow_mixed_cameras: bool = typer.Option(False, "--allow-mixed-cameras"),
    splits: str = typer.Option(None, "--splits", help="also write splits: random | by-dataset"),
    test: str = typer.Option("", "--test", help="by-dataset: test dataset tags, comma separated"),
    val: str = typer.Option("", "--val", help="by-dataset: val dataset tags, comma separated"),
    seed: int = typer.Option(0, "--seed"),
    overwrite: bool = typer.Option(False, "--overwrite"),
) -> None:
    """Merge datasets into one (images renamed <tag>__<name>, per-image provenance columns)."""
    from nvsaug.augment.merge import MergeConfig
    from nvsaug.augment.merge import run as merge

    path = merge(MergeConfig(link=link, allow_mixed_cameras=allow_mixed_cameras, overwrite=overwrite), datasets, out)
    typer.echo(str(path))
    if splits:
        split_cmd(path, mode=splits, fractions="0.6,0.2,0.2", seed=seed, test=test, val=val, val_fraction=0.0)


def split_cmd(
    dataset: Path = typer.Argument(..., help="dataset folder"),
    mode: str = typer.Option("random", "--mode", help="random | by-dataset"),
    fractions: str = typer.Option("0.6,0.2,0.2", "--fractions", help="random: train,val,test"),
    seed: int = typer.Option(0, "--seed"),
    test: str = typer.Option("", "--test", help="by-dataset: test dataset tags, comma separated"),
    val: str = typer.Option("", "--val", help="by-dataset: val dataset tags, comma separated"),
    val_fraction: float = typer.Option(0.0, "--val-fraction", help="by-dataset without --val: share of train"),
) -> None:
    """Write splits/train.txt, val.txt, test.txt (random 60/20/20, or by source dataset)."""
    from nvsaug.augment.merge import split
    from nvsaug.posegen.cli import parse_floats

    fr = parse_floats(fractions, "--fractions")
    if len(fr) != 3:
        raise typer.BadParameter(f"--fractions needs three numbers, got {fractions!r}")
    tags = lambda s: tuple(t for t in s.split(",") if t)  # noqa: E731
    sp = split(dataset, mode, fr, seed, tags(test), tags(val), val_fraction)
    typer.echo(f"{dataset}: train {len(sp['train'])}, val {len(sp['val'])}, test {len(sp['test'])}")


def degrade_cmd(
    generated: Path = typer.Argument(..., help="generated dataset (render-views output)"),
    match: Path = typer.Option(..., "--match", help="real dataset whose look to match (e.g. the mapping run)"),
    out: Path = typer.Option(..., "--out", help="dataset folder to write: GENERATED with degraded images"),
    size: int = typer.Option(224, "--size", help="the pose regressor's input size: statistics compared at SIZE²"),
    max_images: int = typer.Option(60, "--max-images", help="images of each set used for the fit"),
    seed: int = typer.Option(0, "--seed", help="noise seed (per image: name and seed)"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an OUT made from other inputs"),
) -> None:
    """Fit blur, sensor noise, JPEG quality and colour of the real frames (--match) and apply them to the
    generated views; writes OUT/degradation.json with the model and the generated/real statistics before and
    after."""
    import json

    from nvsaug.augment.degrade import DegradeConfig, main

    path = main(DegradeConfig(size=size, max_images=max_images, seed=seed, overwrite=overwrite), generated, match,
                out)
    rep = json.loads((path / "degradation.json").read_text())
    m = rep["model"]
    typer.echo(f"{path}: blur σ {m['blur_sigma']:.2f} px, noise σ {m['noise_sigma']:.2f}, JPEG "
               f"{m['jpeg_quality'] or 'none'}; generated/real before → after: " + ", ".join(
                   f"{k} {rep['ratio_before'][k]:.2f}→{rep['ratio_after'][k]:.2f}"
                   for k in ("brightness", "contrast", "sharpness", "noise") if rep["ratio_before"].get(k)))


def register(app: typer.Typer) -> None:
    app.command("render-views")(render_views)
    app.command("degrade")(degrade_cmd)
    app.command("merge")(merge_cmd)
    app.command("split")(split_cmd)
