"""``main(conf, run, out)``: mapping run → dataset (camera-to-world poses from USBL + altimeter + compass).

Pose of frame ``i`` (ENU world, OpenCV camera)::

    R_wb   = slerp(compass)(t_i)                                              body FLU in ENU
    p_xy   = fix_xy(t_i) − (R_wb · t_body_position)_xy                        linear interpolation
    z      = altimeter_range(t_i) + seabed_z   or   −depth(t_i)               (--z-from)
    T_wc   = [R_wb | (p_xy, z)] · T_body_camera

``T_body_camera`` and ``t_body_position`` (the point the position fixes locate, in the body frame) come
from ``--body-camera``, tf, run.json or the default (:mod:`.extrinsics`); NED logs are converted to
ENU first (:mod:`.navmsgs`). The altimeter range is taken as vertical; depth and range at the body origin.
The intrinsics are checked for plausibility (:mod:`nvsaug.camcheck`) before any frame is written.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nvsaug import __version__
from nvsaug.dataset import Camera, DatasetMeta, Poses, write_dataset_files, write_sensors_csv
from nvsaug.files import atomic_write_json
from nvsaug.geometry import T_to_pose, body_to_camera_pose, interp_positions, pose_to_T

from nvsaug.camcheck import prior_camera, problems
from nvsaug.geometry import quat_to_matrix

from .config import IngestConfig, IngestError
from .extrinsics import Extrinsics, body_positions, resolve
from .images import check_frame, first_frame_size
from .navmsgs import ned_positions_to_enu, ned_quats_to_enu
from .outliers import usbl_outliers
from .source import T_body_camera_from, open_run, resolve_run, find_run_json
from .streams import FrameSource, RunInput
from .sync import bracket_flag, enforce_spacing, gate, interpolate, rate_windows, target_distance
from .writer import REPORT, to_jsonable, write_frame


def _inputs(run: Path, conf: IngestConfig) -> dict[str, Path | None]:
    """The files ingest reads: the run (bag / folder), its run.json when outside it, and the optional
    intrinsics, mounting and mask files; the stage fingerprints their content (:mod:`nvsaug.stage`)."""
    _, path = resolve_run(run)
    rj = find_run_json(run, path)
    if conf.intrinsics not in (None, "auto") and not Path(conf.intrinsics).is_file():  # named before --out is
        raise IngestError(f"{conf.intrinsics}: --intrinsics file not found; pass camera.json, an OpenCV "
                          "calibration YAML or a ROS camera_info YAML, or auto")
    extra = {k: Path(f) if f and Path(f).is_file() else None
             for k, f in (("intrinsics", conf.intrinsics), ("body_camera", conf.body_camera), ("mask", conf.mask))}
    return {"run": path, "run_json": rj if rj and not str(rj).startswith(str(path)) else None, **extra}


def _intact(out: Path) -> bool:
    """A finished ingest whose dataset still reads (its report, poses and images in place)."""
    from nvsaug.dataset import DatasetError, read_dataset

    if not (out / REPORT).is_file():
        return False
    try:
        read_dataset(out)
    except DatasetError:
        return False
    return True


def main(conf: IngestConfig, run: Path, out: Path, console=None, quiet: bool = False, overwrite: bool = False) -> Path:
    """The ingest stage (:mod:`nvsaug.stage`): ``run`` into the dataset folder ``out``; → ``out``. A finished run
    with the same input content and config returns at once; an ``out`` made from others is replaced only with
    ``overwrite``."""
    from nvsaug import stage

    run, out = Path(run), Path(out)
    cfg = conf.to_json()
    inputs = _inputs(run, conf)
    fp = stage.fingerprint(cfg, inputs)
    if stage.is_finished(out, fp) and _intact(out):
        if not quiet:
            from rich.console import Console

            (console or Console()).print(f"ingest: {out} is complete for this run and config; skipping")
        return out
    rep: dict = {}

    def build(dst: Path) -> None:
        (dst / "images").mkdir(parents=True)
        rep.update(_ingest(conf, run, out, dst, cfg, fp[:16], console, quiet))

    stage.run("ingest", out, cfg, inputs, build, overwrite=overwrite, check=_intact)
    if not quiet:
        from .report import print_report

        print_report(rep, console)
    return out


@dataclass
class _Prepared:
    """The opened run with its z reference, extrinsics and checked intrinsics."""

    rin: RunInput
    rj: Path | None
    seabed_z: float | None
    ex: Extrinsics
    camera: Camera
    cam_src: str


@dataclass
class _Selection:
    """The frames kept (indices into the frame source, stamps, image names) and what happened to the others."""

    idx: np.ndarray
    t: np.ndarray
    names: list[str]
    dropped: dict[str, int]
    corrupt: list[dict]
    gaps: dict[str, np.ndarray]
    n_windows_total: int


def _seabed_z(conf: IngestConfig, rin: RunInput, run: Path, where_rj: str) -> float | None:
    """World z of the seabed for an altimeter run (``--seabed-z`` or run.json); None for a depth run."""
    seabed_z = None
    if rin.z_kind == "altimeter":
        seabed_z = conf.seabed_z if conf.seabed_z is not None else rin.run_meta.get("seabed_z")
        if seabed_z is None:
            raise IngestError(f"{run}: seabed_z unknown (world z = altimeter range + seabed_z); pass --seabed-z Z or "
                              "add \"seabed_z\" to run.json beside the bag (or --z-from depth with a depth sensor)")
        try:
            seabed_z = float(seabed_z)
        except (TypeError, ValueError):
            raise IngestError(f"{where_rj}, field 'seabed_z': expected a number, got {seabed_z!r}") from None
    return seabed_z


def _intrinsics(conf: IngestConfig, rin: RunInput) -> tuple[Camera, str]:
    """The camera (``--intrinsics`` auto / FILE, else the run's) and where it came from, checked for plausibility."""
    size = first_frame_size(rin.frames)
    if conf.intrinsics == "auto":
        if size is None:
            raise IngestError(f"{rin.frames.source}: the first frames do not decode, so --intrinsics auto has no "
                              "image size; pass --intrinsics FILE")
        camera, cam_src = prior_camera(*size), "auto (prior f = 1.2·max(w, h); estimate with nvsaug recon --intrinsics auto)"
    elif conf.intrinsics:
        from .calib import read_calibration

        camera, w = read_calibration(Path(conf.intrinsics), size)
        rin.warnings.extend(w)
        cam_src = str(conf.intrinsics)
    else:
        camera, cam_src = rin.camera, rin.topics.get("camera_info", str(Path(rin.path) / "camera.json"))
        if rin.kind != "csv":
            cam_src = f"{rin.path}: topic {cam_src}"
    assert camera is not None
    bad = problems(camera, size)
    if bad:
        raise IngestError(f"{cam_src}: implausible intrinsics: {'; '.join(bad)}. Fix the calibration, pass "
                          "--intrinsics FILE calibrated for these frames, or --intrinsics auto (then "
                          "nvsaug recon --intrinsics auto estimates them)")
    return camera, cam_src


def _prepare(conf: IngestConfig, run: Path) -> _Prepared:
    """Open the run, convert NED logs to ENU, resolve the extrinsics and check the intrinsics."""
    rin, rj = open_run(run, conf)
    where_rj = str(rj) if rj else "run.json"
    seabed_z = _seabed_z(conf, rin, run, where_rj)
    if conf.nav_frame == "ned":
        rin.compass.values = ned_quats_to_enu(rin.compass.values)
        if not rin.position_type.endswith("NavSatFix"):
            rin.usbl.values = ned_positions_to_enu(rin.usbl.values)
    if rin.usbl.values.shape[1] < 4:  # CSV logs: no covariance
        rin.usbl.values = np.column_stack([rin.usbl.values[:, :2], -np.ones((len(rin.usbl.t_ns), 2))])
    ex = resolve(conf.body_camera, conf.body_frame, rin.tf, rin.camera_frame, T_body_camera_from(rin.run_meta, where_rj),
                 where_rj, conf.position_frame or rin.position_frame, conf.position_frame is not None)
    rin.warnings.extend(ex.warnings)
    camera, cam_src = _intrinsics(conf, rin)
    return _Prepared(rin, rj, seabed_z, ex, camera, cam_src)


def _fetch_frames(fr: FrameSource, windows: list, camera: Camera, tmp: Path, console,
                  quiet: bool) -> tuple[dict[int, str], list[dict]]:
    """Write the best candidate of each rate window; fall back to the next one when a frame is corrupt."""
    from rich.progress import Progress

    kept: dict[int, str] = {}
    corrupt: list[dict] = []
    pos = [0] * len(windows)
    pending = set(range(len(windows)))
    with Progress(disable=quiet, console=console, transient=True) as prog:
        task = prog.add_task("ingest: frames", total=len(windows))
        while pending:
            want = {windows[w][pos[w]]: w for w in pending}
            returned: set[int] = set()
            for k, payload in fr.fetch(set(want)):
                returned.add(k)
                w = want[k]
                bad = check_frame(payload, camera)
                if bad is None:
                    kept[k] = write_frame(tmp, int(fr.t_ns[k]), payload)
                    pending.discard(w)
                    prog.advance(task)
                else:
                    corrupt.append({"t_ns": int(fr.t_ns[k]), "where": payload.where, "reason": bad})
                    pos[w] += 1
                    if pos[w] >= len(windows[w]):
                        pending.discard(w)
                        prog.advance(task)
            lost = sorted(set(want) - returned)
            if lost:  # the source did not return a requested frame
                raise IngestError(f"{fr.source}: frame t_ns={int(fr.t_ns[lost[0]])} could not be read back; "
                                  "the input changed during ingest or is damaged")
    return kept, corrupt


def _select_frames(conf: IngestConfig, run: Path, fr: FrameSource, streams: dict, camera: Camera, tmp: Path,
                   console, quiet: bool) -> _Selection:
    """Sync the frames to the sensors, sample them at ``conf.rate``, write them and enforce the spacing."""
    reasons, gaps = gate(fr.t_ns, streams, int(round(conf.max_gap_s * 1e9)))
    usable = np.array([r is None for r in reasons], dtype=bool)
    dropped: dict[str, int] = {}
    for r in reasons:
        if r is not None:
            dropped[r] = dropped.get(r, 0) + 1
    windows = rate_windows(fr.t_ns, usable, conf.rate)
    n_windows_total = int(np.ceil((fr.t_ns[-1] - fr.t_ns[0]) * conf.rate / 1e9 - 0.5 - 1e-9)) + 1

    kept, corrupt = _fetch_frames(fr, windows, camera, tmp, console, quiet)
    if corrupt:
        dropped["corrupt_image"] = len(corrupt)
    idx = np.array(sorted(kept), dtype=np.int64)
    spaced = enforce_spacing(fr.t_ns[idx], target_distance(fr.t_ns[idx], fr.t_ns[0], conf.rate), conf.rate)
    for k in idx[~spaced]:
        (tmp / "images" / kept.pop(int(k))).unlink()
    idx = idx[spaced]
    if len(idx) == 0:
        raise IngestError(f"{run}: no frame could be synced to all sensors (dropped: {dropped}); check that the "
                          f"topics/logs overlap in time, or raise --max-gap (now {conf.max_gap_s} s)")
    t = fr.t_ns[idx]
    names = [kept[int(i)] for i in idx]
    return _Selection(idx, t, names, dropped, corrupt, gaps, n_windows_total)


def _sensor_columns(rin: RunInput, sel: _Selection, vals: dict, rejected_t: np.ndarray) -> dict:
    """``sensors.csv`` columns: the sensor values at each kept frame, their age (``*_dt_ns``) and flags."""
    t, idx, gaps = sel.t, sel.idx, sel.gaps
    flags = []
    f_out = bracket_flag(t, rin.usbl.t_ns, rejected_t)
    c_norm = rin.compass.flags.get("normalised", np.zeros(len(rin.compass.t_ns), bool))
    f_norm = bracket_flag(t, rin.compass.t_ns, rin.compass.t_ns[c_norm])
    for a, b in zip(f_out, f_norm):
        flags.append("|".join(n for n, on in (("usbl_outlier_bridged", a), ("compass_normalised", b)) if on))
    q = vals["compass"]
    zcol = "altimeter_range" if rin.z_kind == "altimeter" else "depth_m"
    cols = {
        "image": sel.names, "t_ns": t.tolist(),
        "usbl_x": vals["usbl"][:, 0].tolist(), "usbl_y": vals["usbl"][:, 1].tolist(),
        zcol: vals["altimeter"].tolist(),
        "compass_qw": q[:, 0].tolist(), "compass_qx": q[:, 1].tolist(), "compass_qy": q[:, 2].tolist(),
        "compass_qz": q[:, 3].tolist(),
        "usbl_dt_ns": gaps["usbl"][idx].tolist(), f"{zcol.split('_')[0]}_dt_ns": gaps["altimeter"][idx].tolist(),
        "compass_dt_ns": gaps["compass"][idx].tolist(), "flags": flags,
    }
    std = rin.usbl.values[:, 2:4]
    if len(std) and np.all(std > 0):  # per-fix position sigma (covariance): recon's alignment weight
        s_xy = interp_positions(t, rin.usbl.t_ns, std)
        cols["usbl_std_x"], cols["usbl_std_y"] = s_xy[:, 0].tolist(), s_xy[:, 1].tolist()
    return cols


def _write_dataset(conf: IngestConfig, run: Path, out: Path, tmp: Path, p: _Prepared, sel: _Selection,
                   streams: dict, rejected_t: np.ndarray) -> dict | None:
    """Poses at the kept frames, ``sensors.csv``, the mask and ``dataset.json`` into ``tmp``; returns the mask info."""
    rin, ex, t, names = p.rin, p.ex, sel.t, sel.names
    vals = interpolate(t, streams)
    z = vals["altimeter"] + p.seabed_z if rin.z_kind == "altimeter" else -vals["altimeter"]
    p_body = np.column_stack([body_positions(vals["usbl"], quat_to_matrix(vals["compass"]), ex.t_body_position), z])
    T_wc = body_to_camera_pose(pose_to_T(p_body, vals["compass"]), ex.T_body_camera)
    pos_c, q_c = T_to_pose(T_wc)
    poses = Poses(names, t, pos_c, q_c)

    write_sensors_csv(tmp / "sensors.csv", _sensor_columns(rin, sel, vals, rejected_t))
    mask_info = _write_mask(conf, tmp, names, p.camera)
    meta = DatasetMeta(
        name=out.name, kind="camera", camera=p.camera, T_body_camera=ex.T_body_camera,
        provenance={"source_run": str(Path(run).resolve()), "input": rin.path, "input_kind": rin.kind,
                    "stage": "ingest", "seabed_z": p.seabed_z, "intrinsics_from": p.cam_src,
                    "extrinsics_from": ex.source, "lever_arm_m": ex.lever_arm().tolist(), "z_from": rin.z_kind,
                    "nav_frame": conf.nav_frame, **({"geo_origin": list(rin.geo_origin)} if rin.geo_origin else {}),
                    **({"mask": {k: v for k, v in mask_info.items() if k != "config"}} if mask_info else {})},
    )
    write_dataset_files(tmp, meta, poses)
    return mask_info


def _ingest(conf: IngestConfig, run: Path, out: Path, tmp: Path, cfg: dict, fp: str, console, quiet: bool) -> dict:
    """Read and check the run, select and write the frames, poses and sensors into ``tmp``; returns the report."""
    p = _prepare(conf, run)
    rin, rj, ex, seabed_z, cam_src = p.rin, p.rj, p.ex, p.seabed_z, p.cam_src

    # USBL outlier gate, then remove rejected fixes.
    streams = {"usbl": rin.usbl, "altimeter": rin.altimeter, "compass": rin.compass}  # "altimeter": the z sensor
    mask, gate_info = usbl_outliers(rin.usbl.t_ns, rin.usbl.values[:, :2], conf.usbl_gate_window,
                                    conf.usbl_gate_sigma, conf.usbl_gate_min_m)
    rejected_t = rin.usbl.t_ns[mask]
    gate_info["t_ns"] = rejected_t.tolist()
    rin.usbl.subset(~mask)
    if len(rin.usbl.t_ns) == 0:
        raise IngestError(f"{rin.usbl.source}: every USBL fix was rejected as an outlier")

    fr = rin.frames
    sel = _select_frames(conf, run, fr, streams, p.camera, tmp, console, quiet)
    idx, t, dropped = sel.idx, sel.t, sel.dropped
    mask_info = _write_dataset(conf, run, out, tmp, p, sel, streams, rejected_t)

    all_t = np.concatenate([fr.t_ns] + [s.t_ns for s in streams.values()])
    rep = {
        "complete": True,
        "tool_version": __version__,
        "out": str(out),
        "config": cfg,
        "source": {"run": str(run), "input": rin.path, "kind": rin.kind, "topics": rin.topics,
                   "run_json": str(rj) if rj else None, "fingerprint": fp, "intrinsics_from": cam_src,
                   "seabed_z": seabed_z, "z_from": rin.z_kind, "position_type": rin.position_type or "csv",
                   "nav_frame": conf.nav_frame, "geo_origin": list(rin.geo_origin) if rin.geo_origin else None,
                   "geo_origin_from": rin.geo_origin_source},
        "extrinsics": ex.to_json() | {"tf": rin.tf.to_json() if rin.tf is not None else None,
                                      "camera_frame": rin.camera_frame, "body_frame": conf.body_frame},
        "frames": {"read": fr.read, "kept": len(idx), "dropped": dropped,
                   "not_selected_by_rate": int(fr.read - len(idx) - sum(dropped.values())),
                   "rate_windows_without_frame": int(sel.n_windows_total - len(idx)),
                   "notes": fr.notes, "corrupt": sel.corrupt},
        "camera_stream": {"source": fr.source, "read": fr.read, "rate_hz": fr.rate_hz()},
        "sensors": {s.name: {"source": s.source, "read": s.read, "used": int(len(s.t_ns)), "rate_hz": s.rate_hz(),
                        "skipped": s.skipped, "notes": s.notes} for n, s in streams.items()},
        "usbl_outliers": gate_info,
        "mask": mask_info,
        "time_span": {"run_start_ns": int(all_t.min()), "run_end_ns": int(all_t.max()),
                      "run_s": float((all_t.max() - all_t.min()) / 1e9),
                      "kept_start_ns": int(t[0]), "kept_end_ns": int(t[-1]), "kept_s": float((t[-1] - t[0]) / 1e9)},
        "warnings": rin.warnings,
    }
    rep = to_jsonable(rep)
    atomic_write_json(tmp / REPORT, rep)
    return rep


def _write_mask(conf: IngestConfig, tmp: Path, names: list[str], camera) -> dict | None:
    """``images_mask.png`` (:mod:`nvsaug.mask`): detected on the kept frames, or ``--mask FILE``; None: no mask."""
    from nvsaug.files import decode_image
    from nvsaug.mask import MASK_NAME, MaskConfig, detect_static_mask, read_mask_file, sample_frames, write_mask

    if conf.mask == "none":
        return None
    if conf.mask != "auto":
        keep = read_mask_file(conf.mask, camera.width, camera.height)
        info = {"method": "file", "source": str(Path(conf.mask).resolve()), "masked_share": float(1.0 - keep.mean())}
    else:
        mc = MaskConfig()
        frames = [decode_image(tmp / "images" / n) for n in sample_frames(names, mc.max_frames)]  # BGR: grey only
        keep, info = detect_static_mask([f[..., ::-1] for f in frames], mc)
        if keep.all():
            return {**info, "file": None}
    write_mask(tmp / MASK_NAME, keep)
    return {**info, "file": MASK_NAME}
