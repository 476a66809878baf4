"""New camera poses from a dataset's poses: vary depth and standoff; orient by policy (keep, aim, perturb).

For a source pose with centre ``c``, rotation ``R_wc`` and optical axis ``a = R_wc·[0, 0, 1]ᵀ``:

- depth offset ``δ`` (metres, positive = deeper, depth = −z):   ``c' = c − δ·e_z``
- standoff offset ``Δ`` (metres, positive = farther away):      ``c' = c − Δ·a``
- standoff scale ``s`` (new standoff = ``s·d``):                ``c' = c + (1 − s)·d·a``

``d`` is the source's *measured* standoff: the median z-depth of probe rays cast through an
``nx × ny`` pixel grid of the source camera against the structure (mesh, recon points or field depth).
The orientation of each candidate follows ``orientation`` (:mod:`nvsaug.posegen.orientation`: ``keep`` the source
rotation, ``aim`` at the point the source view was centred on, ``perturb`` by ``rotation_deg`` per axis, or a
mixture); the rejection tests below see the final pose. A grid draw takes every combination of {0} ∪ depth offsets with {none} ∪ standoff variations except the
unchanged pose; a random draw takes ``per_pose`` uniform samples from the same ranges.

Candidates are rejected, first failing test wins, and counted by reason:
``above_water`` (z > surface_z), ``too_low`` (z < seabed_z + min_altitude: an ROV keeps off the seabed, and a
camera a few decimetres above it looks at seabed no mapping frame saw from so near), ``outside_volume`` (outside the box of
structure and source cameras grown by ``volume_margin``), ``too_close`` (nearest structure point closer than
``clearance``, or beyond a surface: the segment from the source camera to the candidate crosses the
structure, or most probe rays first hit a back face of an oriented surface), ``standoff_unknown`` (a standoff variation of a source whose probe rays hit nothing),
``unmapped_view`` (more than ``max_unmapped`` of the probe rays hit no structure within ``max_range``).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from nvsaug.errors import ConfigError, NvsaugError
from nvsaug.dataset import Camera, DatasetError, Poses, read_dataset, write_poses_csv
from nvsaug.files import atomic_write_json
from nvsaug.geometry import matrix_to_quat
from nvsaug.posegen.orientation import DEFAULT_ORIENTATION, applied_rotvec_deg, assign, orient, parse_mixture
from nvsaug.posegen.structure import PointStructure, Structure, pixel_rays, points_from_field

REASONS = ("above_water", "too_low", "outside_volume", "too_close", "standoff_unknown", "unmapped_view")
EXTRA_COLUMNS = ("source_image", "depth_offset", "standoff_shift", "standoff_m", "orientation", "rotation_deg",
                 "rot_x_deg", "rot_y_deg", "rot_z_deg")


@dataclass
class PosegenConfig:
    depth_offsets: tuple[float, ...] = ()      #: metres, positive = deeper (z' = z − δ)
    standoff_offsets: tuple[float, ...] = ()   #: metres, positive = farther from the structure
    standoff_scales: tuple[float, ...] = ()    #: new standoff = s · measured standoff
    mode: str = "grid"                         #: "grid" (all combinations) | "random" (per_pose draws)
    per_pose: int = 4                          #: random draws per source pose
    count: int | None = None                   #: cap on the accepted poses (seeded uniform subset)
    seed: int = 0
    stride: int = 1                            #: use every stride-th source pose
    clearance: float = 0.3                     #: metres
    max_unmapped: float = 0.5                  #: fraction of probe rays allowed to miss
    max_range: float | None = None             #: metres; default: diagonal of the mapped volume
    volume_margin: float = 0.5                 #: metres added around structure ∪ cameras
    surface_z: float = 0.0
    seabed_z: float | None = None              #: default: estimated from the structure
    #: metres above seabed_z that a new camera keeps. On the paper benchmark's D4 every planned view below 20 dB
    #: that trust kept (20 of 336 on the level run) was within 0.5 m of the seabed (0.3 m removed 4 of them)
    min_altitude: float = 0.5
    probe_nx: int = 8
    probe_ny: int = 6
    #: orientation policy or mixture (nvsaug.posegen.orientation), e.g. "keep", "aim", "keep:0.5,aim:0.5"
    orientation: str = DEFAULT_ORIENTATION
    rotation_deg: float = 5.0                  #: σ per camera axis of the perturb policy (degrees)

    def __post_init__(self):
        self.depth_offsets = tuple(float(v) for v in self.depth_offsets)
        self.standoff_offsets = tuple(float(v) for v in self.standoff_offsets)
        self.standoff_scales = tuple(float(v) for v in self.standoff_scales)
        if self.mode not in ("grid", "random"):
            raise ConfigError(f"posegen mode must be 'grid' or 'random', got {self.mode!r}")
        if any(s <= 0 for s in self.standoff_scales):
            raise ConfigError(f"standoff scales must be > 0, got {self.standoff_scales}")
        if not (self.depth_offsets or self.standoff_offsets or self.standoff_scales):
            raise ConfigError("nothing to vary: give --depth-offsets and/or --standoff-offsets/--standoff-scales")
        if self.count is not None and self.count < 1:
            raise ConfigError(f"count must be ≥ 1, got {self.count}")
        if self.stride < 1 or self.per_pose < 1:
            raise ConfigError("stride and per_pose must be ≥ 1")
        if not (np.isfinite(self.min_altitude) and self.min_altitude >= 0):
            raise ConfigError(f"min_altitude must be ≥ 0 metres, got {self.min_altitude}")
        if not (np.isfinite(self.rotation_deg) and self.rotation_deg >= 0):
            raise ConfigError(f"rotation_deg must be ≥ 0, got {self.rotation_deg}")
        parse_mixture(self.orientation)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class PosegenResult:
    poses: Poses
    extra: dict[str, list]
    counts: dict[str, int]
    info: dict = field(default_factory=dict)


def _variations(conf: PosegenConfig, rng: np.random.Generator) -> list[tuple[float, str, float]]:
    """(depth offset, standoff kind 'none' | 'offset' | 'scale', value) for one source pose."""
    if conf.mode == "grid":
        stand = [("none", 0.0)] + [("offset", v) for v in conf.standoff_offsets if v != 0] \
            + [("scale", v) for v in conf.standoff_scales if v != 1]
        depths = [0.0] + [v for v in conf.depth_offsets if v != 0]
        return [(d, k, v) for d in depths for k, v in stand if not (d == 0 and k == "none")]
    D = (0.0,) + conf.depth_offsets
    kinds = (["offset"] if conf.standoff_offsets else []) + (["scale"] if conf.standoff_scales else [])
    out = []
    for _ in range(conf.per_pose):
        d = float(rng.uniform(min(D), max(D))) if conf.depth_offsets else 0.0
        if kinds:
            k = kinds[int(rng.integers(len(kinds)))]
            vals = (0.0,) + conf.standoff_offsets if k == "offset" else (1.0,) + conf.standoff_scales
            out.append((d, k, float(rng.uniform(min(vals), max(vals)))))
        else:
            out.append((d, "none", 0.0))
    return out


def _probe(structure: Structure, centres: np.ndarray, R: np.ndarray, rays_c: np.ndarray, max_range: float):
    """Cast the probe rays of each pose.

    Returns hit mask (N, M), median z-depth of the hits (N,) (nan if none), fraction of back-face hits (N,).
    """
    dirs = np.einsum("nij,mj->nmi", R, rays_c)
    org = np.broadcast_to(centres[:, None, :], dirs.shape)
    t, back = structure.cast(org.reshape(-1, 3), dirs.reshape(-1, 3), with_backface=True)
    t, back = t.reshape(len(centres), len(rays_c)), back.reshape(len(centres), len(rays_c))
    hit = np.isfinite(t) & (t <= max_range)
    z = np.where(hit, t * rays_c[None, :, 2], np.nan)
    with np.errstate(all="ignore"):
        med = np.full(len(centres), np.nan)
        has = hit.any(axis=1)
        med[has] = np.nanmedian(z[has], axis=1)
    return hit, med, back.mean(axis=1)


def altimeter_seabed(ds, min_readings: int = 5) -> float | None:
    """Seabed height (world z) from the vehicle's altimeter: the median over frames of ``z_camera − range``
    (``sensors.csv`` ``altimeter_range``; a vertical altimeter, its offset from the camera neglected); None without
    the column or with fewer than ``min_readings`` readings."""
    p = ds.sensors_path()
    if not p.is_file():
        return None
    from nvsaug.dataset import read_sensors_csv

    cols = read_sensors_csv(p)
    if "altimeter_range" not in cols:
        return None
    row = {n: i for i, n in enumerate(cols["image"])}
    idx = ds.poses.index()
    pairs = [(ds.poses.positions[idx[n]][2], cols["altimeter_range"][row[n]]) for n in ds.poses.images if n in row]
    z = np.array([zc - r for zc, r in pairs if np.isfinite(r) and r > 0])
    return float(np.median(z)) if len(z) >= min_readings else None


def generate_poses(conf: PosegenConfig, poses: Poses, camera: Camera, structure: Structure,
                   progress: bool = False, seabed_hint: float | None = None) -> PosegenResult:
    """Candidate poses from ``poses`` (rows in source order), filtered against ``structure``. The seabed is
    ``conf.seabed_z`` when given, else the lower of the structure's estimate and ``seabed_hint`` (the altimeter's,
    :func:`altimeter_seabed`): sparse points of a turbid run end above the seabed (the paper benchmark's sea D5:
    −3.6 … −4.0 m from its points, −5.0 m true)."""
    rng = np.random.default_rng(conf.seed)
    src = poses.subset(np.arange(0, len(poses), conf.stride))
    T = src.matrices()
    C, R = T[:, :3, 3], T[:, :3, :3]
    axis = R[:, :, 2]
    rays_c = pixel_rays(camera, conf.probe_nx, conf.probe_ny)

    lo = np.minimum(structure.points_lo, C.min(0) if len(C) else structure.points_lo) - conf.volume_margin
    hi = np.maximum(structure.points_hi, C.max(0) if len(C) else structure.points_hi) + conf.volume_margin
    max_range = conf.max_range if conf.max_range else float(np.linalg.norm(hi - lo))
    seabed, seabed_from = (conf.seabed_z, "seabed_z") if conf.seabed_z is not None else (structure.seabed_z, "structure")
    if conf.seabed_z is None and seabed_hint is not None and seabed_hint < seabed:
        seabed, seabed_from = float(seabed_hint), "altimeter"

    _, d_src, _ = _probe(structure, C, R, rays_c, max_range)

    cand = _candidates(conf, rng, C, axis, d_src)
    n = len(cand.src)
    cs, cc = cand.src, cand.centres
    targets = C + d_src[:, None] * axis  # the point each source centred on (NaN where its standoff is unknown)
    rng_o = np.random.default_rng([conf.seed, 1])  # its own stream: the keep policy draws as before
    asked = assign(parse_mixture(conf.orientation), n, rng_o)
    Rc, policy = orient(asked, R[cs], cc, targets[cs], conf.rotation_deg, rng_o)

    reason, d_new = _reject_candidates(conf, structure, cand, Rc, C, lo, hi, seabed, rays_c, max_range)
    ok = np.flatnonzero(reason == "") if n else np.zeros(0, int)
    counts = {"candidates": int(n), **{r: int(np.sum(reason == r)) for r in REASONS}, "accepted": int(len(ok))}
    if conf.count is not None and len(ok) > conf.count:
        ok = np.sort(rng.choice(ok, size=conf.count, replace=False))
    counts["capped"] = counts["accepted"] - int(len(ok))
    counts["written"] = int(len(ok))

    out, extra = _accepted_table(src, R, cand, Rc, policy, d_new, ok)
    counts["aim_fallback"] = int(np.sum((asked == "aim") & (policy != "aim")))
    info = {"orientation_asked": {k: int(np.sum(asked == k)) for k in ("keep", "aim", "perturb")},
            "seabed_z": float(seabed), "seabed_from": seabed_from, "surface_z": conf.surface_z, "max_range": max_range,
            "volume_lo": lo.tolist(), "volume_hi": hi.tolist(), "source_poses": len(src),
            "source_standoff_median": float(np.nanmedian(d_src)) if np.isfinite(d_src).any() else None}
    return PosegenResult(out, extra, counts, info)


@dataclass
class _Candidates:
    """The candidate poses before orientation, one entry per (source pose, variation)."""

    src: np.ndarray            #: index of the source pose
    var: list[int]             #: index of the variation within its source pose
    depth_offset: list[float]
    shift: list[float]         #: standoff shift along the optical axis (metres, positive = farther)
    unknown: list[bool]        #: a standoff scale of a source whose standoff is unknown
    centres: np.ndarray        #: (N, 3) camera centres


def _candidates(conf: PosegenConfig, rng: np.random.Generator, C: np.ndarray, axis: np.ndarray,
                d_src: np.ndarray) -> _Candidates:
    """Each source pose's variations (drawn from ``rng`` in source order) as moved camera centres."""
    cand_src, cand_var, cand_dd, cand_shift, cand_c, cand_unknown = [], [], [], [], [], []
    for i in range(len(C)):
        for k, (dd, kind, val) in enumerate(_variations(conf, rng)):
            if kind == "offset":
                shift, unknown = val, False
            elif kind == "scale":
                unknown = not np.isfinite(d_src[i])
                shift = 0.0 if unknown else (val - 1.0) * d_src[i]
            else:
                shift, unknown = 0.0, False
            cand_src.append(i)
            cand_var.append(k)
            cand_dd.append(dd)
            cand_shift.append(shift)
            cand_unknown.append(unknown)
            cand_c.append(C[i] - dd * np.array([0.0, 0.0, 1.0]) - shift * axis[i])
    return _Candidates(np.asarray(cand_src, int), cand_var, cand_dd, cand_shift, cand_unknown,
                       np.asarray(cand_c, float).reshape(-1, 3))


def _reject_candidates(conf: PosegenConfig, structure: Structure, cand: _Candidates, Rc: np.ndarray, C: np.ndarray,
                       lo: np.ndarray, hi: np.ndarray, seabed: float, rays_c: np.ndarray,
                       max_range: float) -> tuple[np.ndarray, np.ndarray]:
    """(first failing test per candidate, "" when it passes all; measured standoff of those that reach the probe
    tests, NaN for the others)."""
    cs, cc = cand.src, cand.centres
    n = len(cs)
    reason = np.full(n, "", dtype=object)
    d_new = np.full(n, np.nan)

    def reject(mask: np.ndarray, why: str):
        m = mask & (reason == "")
        reason[m] = why

    if n:
        reject(cc[:, 2] > conf.surface_z, "above_water")
        reject(cc[:, 2] < seabed + conf.min_altitude, "too_low")
        reject(np.any((cc < lo) | (cc > hi), axis=1), "outside_volume")
        live = np.flatnonzero(reason == "")
        near = np.full(n, np.inf)
        near[live] = structure.nearest(cc[live])
        hit, med, back = _probe(structure, cc[live], Rc[live], rays_c, max_range)
        inside = np.zeros(n, bool)
        inside[live] = back > 0.5  # most probe rays leave through a back face: the camera is inside
        # line of sight from the source camera: a candidate beyond a surface crossed the structure
        seg = cc[live] - C[cs[live]]
        L = np.linalg.norm(seg, axis=1)
        moved = L > 1e-9
        t_seg = np.full(len(live), np.inf)
        if moved.any():
            t_seg[moved] = structure.cast(C[cs[live]][moved], seg[moved] / L[moved, None])
        inside[live] |= t_seg < L
        reject((near < conf.clearance) | inside, "too_close")
        reject(np.asarray(cand.unknown, bool), "standoff_unknown")
        d_new[live] = med
        miss_frac = np.zeros(n)
        miss_frac[live] = 1.0 - hit.mean(axis=1)
        reject(miss_frac > conf.max_unmapped, "unmapped_view")
    return reason, d_new


def _accepted_table(src: Poses, R: np.ndarray, cand: _Candidates, Rc: np.ndarray, policy: np.ndarray,
                    d_new: np.ndarray, ok: np.ndarray) -> tuple[Poses, dict[str, list]]:
    """The accepted candidates ``ok`` as poses (named ``<source stem>_vNN.png``) and their extra columns."""
    cs, cc = cand.src, cand.centres
    names = []
    for j in ok:
        stem = Path(src.images[cs[j]]).stem
        names.append(f"{stem}_v{cand.var[j]:02d}.png")
    out = Poses(names, src.t_ns[cs[ok]], cc[ok], matrix_to_quat(Rc[ok]) if len(ok) else np.zeros((0, 4)))
    rv = applied_rotvec_deg(R[cs[ok]], Rc[ok]) if len(ok) else np.zeros((0, 3))
    extra = {
        "source_image": [src.images[cs[j]] for j in ok],
        "depth_offset": [_fmt(cand.depth_offset[j]) for j in ok],
        "standoff_shift": [_fmt(cand.shift[j]) for j in ok],
        "standoff_m": [_fmt(d_new[j]) for j in ok],
        "orientation": [str(policy[j]) for j in ok],
        "rotation_deg": [_fmt(v) for v in np.linalg.norm(rv, axis=1)],
        **{f"rot_{a}_deg": [_fmt(v) for v in rv[:, k]] for k, a in enumerate("xyz")},
    }
    return out, extra


def _fmt(v: float) -> str:
    return "nan" if not np.isfinite(v) else f"{float(v):.6g}"


def load_structure(poses: Poses | None = None, mesh: Path | None = None, points: Path | None = None,
                   field=None, voxel: float | None = None) -> Structure:
    """Exactly one of ``mesh`` (file), ``points`` (PLY), ``field`` (a renderer or a field folder)."""
    given = [x is not None for x in (mesh, points, field)]
    if sum(given) != 1:
        raise ConfigError("give exactly one structure: --mesh MESH, --points PLY or --field FIELD")
    if mesh is not None:
        return Structure.from_mesh_file(mesh)
    if points is not None:
        return PointStructure.from_ply(points, voxel)
    renderer = field
    if isinstance(field, (str, Path)):
        from nvsaug.render.api import load_field

        renderer = load_field(Path(field))
    if poses is None:
        raise ConfigError("a field structure needs the source poses to back-project depth from")
    pts = points_from_field(renderer, poses.matrices())
    if len(pts) < 8:
        raise NvsaugError(f"field {field}: fewer than 8 opaque depth samples at the source poses; "
                         "is the field trained on this dataset?")
    return PointStructure(pts, voxel, source=f"field:{field}" if isinstance(field, (str, Path)) else "field",
                          digest=getattr(renderer, "digest", ""))


def _finished(out: Path, report_path: Path, key: str, overwrite: bool) -> bool:
    """True when ``out`` is this run; raises when it is another and ``overwrite`` is not given."""
    if not out.exists() and not report_path.exists():
        return False
    try:
        same = json.loads(report_path.read_text()).get("params_hash") == key if report_path.is_file() else False
    except (json.JSONDecodeError, OSError):
        same = False
    if same and out.is_file():
        return True
    if not overwrite:
        from nvsaug.stage import refuse

        refuse(out, "poses made from other inputs or options")
    return False


def main(conf: PosegenConfig, dataset: Path, out: Path, mesh: Path | None = None, points: Path | None = None,
         field: Path | None = None, voxel: float | None = None, overwrite: bool = False) -> Path:
    """Write ``out`` (poses CSV + columns source_image, depth_offset, standoff_shift, standoff_m) and
    ``out.with_suffix('.json')`` (parameters, structure, counts by reason).

    The stage rule of :mod:`nvsaug.stage` for a file output: a finished run with the same fingerprint (config +
    input content, ``params_hash``) returns at once; an ``out`` made from other inputs is replaced only with
    ``overwrite``."""
    dataset, out = Path(dataset), Path(out)
    ds = read_dataset(dataset, check_images=False)
    struct_src = mesh or points or field
    from nvsaug.stage import fingerprint

    # the content of the inputs (a field folder by its files' digests), not their paths
    key = fingerprint({"conf": conf.to_dict(), "voxel": voxel, "structure_kind": "mesh" if mesh else
                       "points" if points else "field"},
                      {"dataset": [dataset / "dataset.json", dataset / "poses.csv"], "structure": struct_src,
                       "sensors": ds.sensors_path() if ds.sensors_path().is_file() else None})
    report_path = out.with_suffix(".json")
    if _finished(out, report_path, key, overwrite):
        return out
    structure = load_structure(ds.poses, mesh=mesh, points=points, field=field, voxel=voxel)
    res = generate_poses(conf, ds.poses, ds.meta.camera, structure, seabed_hint=altimeter_seabed(ds))
    if res.counts["written"] == 0:
        raise DatasetError(dataset, f"posegen accepted no pose (counts {res.counts}); relax --clearance / "
                           "--max-unmapped or use smaller offsets")
    write_poses_csv(out, res.poses, res.extra)
    atomic_write_json(report_path, {"params_hash": key, "source_dataset": str(dataset), "config": conf.to_dict(),
                                    "structure": structure.describe(), "counts": res.counts, **res.info})
    return out
