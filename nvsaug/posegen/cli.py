"""``nvsaug posegen``: new camera poses at other depths and standoffs, filtered against the structure."""

from __future__ import annotations

from pathlib import Path

import typer

from nvsaug.posegen.orientation import DEFAULT_ORIENTATION

# Options shared with `render-views --from` (typer OptionInfo objects may be reused as defaults).
OPT = {
    "depth_offsets": typer.Option("", "--depth-offsets", help="metres, comma separated, positive = deeper "
                                  "(z' = z − δ), e.g. -1,-0.5,0.5,1"),
    "standoff_offsets": typer.Option("", "--standoff-offsets", help="metres along the optical axis, positive = "
                                     "farther from the structure, e.g. -0.5,0.5"),
    "standoff_scales": typer.Option("", "--standoff-scales", help="new standoff = s × measured standoff, "
                                    "e.g. 0.75,1.25"),
    "mode": typer.Option("grid", "--mode", help="grid (every combination) | random (--per-pose draws)"),
    "per_pose": typer.Option(4, "--per-pose", help="random draws per source pose"),
    "count": typer.Option(None, "--count", help="cap on the poses kept (seeded uniform subset)"),
    "seed": typer.Option(0, "--seed"),
    "stride": typer.Option(1, "--stride", help="use every k-th source pose"),
    "clearance": typer.Option(0.3, "--clearance", help="minimum distance to the structure (m)"),
    "max_unmapped": typer.Option(0.5, "--max-unmapped", help="max fraction of probe rays that hit no structure"),
    "max_range": typer.Option(None, "--max-range", help="probe ray range (m); default: mapped-volume diagonal"),
    "seabed_z": typer.Option(None, "--seabed-z", help="seabed height (m, world z); default: from the structure"),
    "surface_z": typer.Option(0.0, "--surface-z", help="water surface height (m, world z)"),
    "min_altitude": typer.Option(0.5, "--min-altitude", help="metres above the seabed that a new camera keeps"),
    "voxel": typer.Option(None, "--voxel", help="voxel edge (m) for point structures; default: from spacing"),
    "orientation": typer.Option(DEFAULT_ORIENTATION, "--orientation", help="keep (the source rotation) | aim (look at the "
                                "point the source view was centred on, roll level) | perturb (--rotation-deg per "
                                "axis) | a mixture, e.g. keep:0.5,aim:0.5"),
    "rotation_deg": typer.Option(5.0, "--rotation-deg", help="perturb: σ of the random rotation per camera axis "
                                 "(degrees)"),
}
#: the PosegenConfig fields that the options above set (voxel belongs to the structure)
CONFIG_OPTIONS = tuple(k for k in OPT if k != "voxel")


def parse_floats(text: str | None, what: str) -> tuple[float, ...]:
    """``"-1,-0.5,0.5"`` → ``(-1.0, -0.5, 0.5)``; empty → ``()``."""
    if not text:
        return ()
    try:
        return tuple(float(v) for v in text.replace(" ", "").split(",") if v)
    except ValueError:
        raise typer.BadParameter(f"{what} must be comma-separated numbers, got {text!r}") from None


def config_from_options(**options):
    """A PosegenConfig from the CLI options (names of :data:`OPT`); omitted ones take their CLI default."""
    from nvsaug.posegen.core import PosegenConfig

    unknown = set(options) - set(CONFIG_OPTIONS)
    if unknown:
        raise TypeError(f"config_from_options: unknown option(s) {sorted(unknown)}")
    o = {k: options.get(k, OPT[k].default) for k in CONFIG_OPTIONS}
    for k in ("depth_offsets", "standoff_offsets", "standoff_scales"):
        o[k] = parse_floats(o[k], "--" + k.replace("_", "-"))
    return PosegenConfig(**o)


def posegen(
    dataset: Path = typer.Argument(..., help="source dataset (dataset.json, poses.csv)"),
    out: Path = typer.Option(..., "--out", help="poses CSV to write (a .json report is written beside it)"),
    field: Path = typer.Option(None, "--field", help="trained field: structure = its depth at the source poses"),
    points: Path = typer.Option(None, "--points", help="recon sparse points (RECON/points3D.ply)"),
    mesh: Path = typer.Option(None, "--mesh", help="structure mesh in the world frame (.ply/.glb/.obj)"),
    depth_offsets: str = OPT["depth_offsets"], standoff_offsets: str = OPT["standoff_offsets"],
    standoff_scales: str = OPT["standoff_scales"], mode: str = OPT["mode"], per_pose: int = OPT["per_pose"],
    count: int = OPT["count"], seed: int = OPT["seed"], stride: int = OPT["stride"],
    clearance: float = OPT["clearance"], max_unmapped: float = OPT["max_unmapped"],
    max_range: float = OPT["max_range"], seabed_z: float = OPT["seabed_z"], surface_z: float = OPT["surface_z"],
    min_altitude: float = OPT["min_altitude"],
    voxel: float = OPT["voxel"], orientation: str = OPT["orientation"], rotation_deg: float = OPT["rotation_deg"],
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an OUT made from other inputs/options"),
) -> None:
    """New poses from DATASET's poses (orientation by --orientation), rejected and counted by reason; writes the
    poses with their source frame (column source_image) and the orientation applied (orientation, rot_*_deg)."""
    import json

    from rich.console import Console
    from rich.table import Table

    from nvsaug.posegen.core import REASONS, main

    conf = config_from_options(
        depth_offsets=depth_offsets, standoff_offsets=standoff_offsets, standoff_scales=standoff_scales, mode=mode,
        per_pose=per_pose, count=count, seed=seed, stride=stride, clearance=clearance, max_unmapped=max_unmapped,
        max_range=max_range, seabed_z=seabed_z, surface_z=surface_z, min_altitude=min_altitude,
        orientation=orientation, rotation_deg=rotation_deg)
    if sum(x is not None for x in (field, points, mesh)) != 1:
        raise typer.BadParameter("give exactly one of --field, --points, --mesh")
    path = main(conf, dataset, out, mesh=mesh, points=points, field=field, voxel=voxel, overwrite=overwrite)
    counts = json.loads(path.with_suffix(".json").read_text())["counts"]
    t = Table(title=f"posegen → {path}")
    t.add_column("")
    t.add_column("poses", justify="right")
    for k in ("candidates", *REASONS, "accepted", "capped", "written"):
        t.add_row(k, str(counts[k]))
    Console().print(t)


def register(app: typer.Typer) -> None:
    app.command("posegen")(posegen)
