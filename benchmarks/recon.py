"""Benchmark of ``nvsaug recon``: registered fraction, reprojection error, alignment error, time per step.

Cases
    basin-clear            synthetic 20 s clear basin run, ingested at 5 Hz (100 frames), sequential matching
    basin-clear-60s        the same scene and seed over 60 s (300 frames, ≈ 115 USBL fixes): the alignment floor
                           (the USBL's mean error over the run, see nvsaug.recon.evaluate) falls like 1/√fixes
    basin-clear-540        108 s: 540 frames, the size of the paper's NVS set (target: < 10 min on 2
                           cores); every case reports the recon's peak resident memory
    basin-clear-2000       400 s: 2,000 frames (long-run target: < 30 min on 2 cores)
    basin-overlay          the clear basin with a burned-in clock and a fixed occluder (synth --overlay), ingested
                           with its detected static-overlay mask (images_mask.png: no SIFT features there)
    basin-overlay-nomask   the same run ingested with --mask none: features on the overlay match across frames
    basin-sea              the same trajectory in sea turbidity, no enhancement
    basin-sea+clahe        sea turbidity, CLAHE on luminance before feature extraction
    basin-sea+grayworld    sea turbidity, gray-world white balance before feature extraction
    basin-fisheye          the clear basin through an equidistant fisheye lens (synth --lens fisheye), ingested with
                           its true calibration as a ROS camera_info YAML (distortion_model: equidistant)
    basin-1080-overlay-barrel  a 1920x1080 run (20 s, 100 frames) with a burned-in clock and a fixed occluder
                           (synth --overlay) through a barrel lens (synth --lens barrel: k1 −0.30), whose
                           calibration is given only as a ROS camera_info YAML (plumb_bob); SIFT on frames downscaled
                           to 1600 px (``ReconConfig.max_image_size``), the overlay masked as detected by ingest
    basin-720-220          a 1280x720 run of 220 frames (44 s at 5 Hz), the size of a real pool sequence (target:
                           ≤ 6 min on 2 cores), recon defaults
    basin-720-220-small    the same frames, SIFT on frames downscaled to 960 px with 4,096 features
    basin-720-220-auto     the same run without a calibration: ingest and recon ``--intrinsics auto`` (as the
                           real 720p pool sequence was mapped)
    basin-fisheye-auto     the same frames without a calibration: ingest --intrinsics auto, recon --intrinsics auto
                           --camera-model OPENCV_FISHEYE (k1..k4 estimated in bundle adjustment)
    fox                    the real instant-ngp fox images (50 present of 67 listed), aligned to the
                           centres of their transforms.json (imported with nvsaug.exports.import_transforms)

Outcome cases (``--mapper-seeds N``: one recon per mapper seed 0 … N−1 of the same frames, features and matches
reused; reported: the share that passes recon's own checks, the share within the issue's target of a median
camera error ≤ 10 cm and a worst ≤ 25 cm, the median and worst of those errors, the time, and per seed the
cause a failed one gave):
    sea-forward            the paper benchmark's D5 held level: basin, sea turbidity, pitch 8°, −1.5 m, 87
                           frames at 5 Hz (17.4 s), recon ``--enhance clahe`` as paper.py runs it
    sea-forward-pillar     the same flight past the pillar scene (a second structure)
    sea-forward-fx1.5      sea-forward with dataset.json's fx, fy 1.5× too long (a wrong calibration: the verdict
                           should name it)
    sea-forward-deep-arm   another flight of the same kind: −2.5 m, the camera 0.5 m ahead of and 0.2 m above the
                           USBL transponder (a lever arm in /tf_static), other noise draws (seed 7)

Error against truth: synthetic cases use gt_camera_poses.csv (and show the USBL/compass poses' own error
for reference, and the alignment floor ‖mean USBL error‖ over the registered frames); fox uses the
transforms.json poses (so its "truth" is COLMAP's own earlier solution).

Usage: ``python benchmarks/recon.py [--cases basin-clear,fox] [--threads 2] [--keep] [--recon-opts prior_ba=false]``
(``--recon-opts``: ReconConfig overrides for every case; a plain case's row and folder then carry them); prints a table
and writes ``benchmarks/out/recon.json``. Runs are cached under ``benchmarks/out/cache`` (synthetic runs)
and ``benchmarks/out/recon_runs`` (reconstructions; removed before each case unless ``--keep``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

ROOT = Path(__file__).resolve().parent
OUT = ROOT / "out"
FOX = ROOT.parent.parent / "shared" / "data" / "fox" / "transforms.json"
CASES = ["basin-clear", "basin-clear-60s", "basin-clear-540", "basin-clear-2000", "basin-clear-540-global",
         "basin-clear-2000-global", "basin-overlay", "basin-overlay-nomask", "basin-sea", "basin-sea+clahe",
         "basin-sea+grayworld", "basin-fisheye", "basin-fisheye-auto", "basin-1080-overlay-barrel", "basin-720-220",
         "basin-720-220-small", "basin-720-220-auto", "fox"]
#: recon settings of the 720p cases besides the defaults (SIFT on the full 1280×720 frames, 8,192 features)
SMALL_720 = dict(max_image_size=960, max_num_features=4096)
SEED_CASES = {"sea-forward": "basin", "sea-forward-pillar": "pillar", "sea-forward-fx1.5": "basin",
              "sea-forward-deep-arm": "basin"}
#: outcome cases on another flight: SynthConfig overrides (depth, lever arm, noise seed)
SEED_FLIGHTS = {"sea-forward-deep-arm": {"depth": -2.5, "lever_arm": (0.5, 0.0, 0.2), "seed": 7}}


def ros_camera_info_yaml(cam, path: Path) -> Path:
    """A ROS camera_info YAML of ``cam`` (equidistant for a fisheye, else plumb_bob)."""
    model = "equidistant" if cam.is_fisheye else "plumb_bob"
    K = [cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0]
    path.write_text(f"image_width: {cam.width}\nimage_height: {cam.height}\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
                    f"  data: {K}\ndistortion_model: {model}\ndistortion_coefficients:\n  rows: 1\n  cols: 4\n"
                    f"  data: {list(cam.distortion)}\n")
    return path


def synth_dataset(turbidity: str, seconds: float = 20.0, overlay: bool = False,
                  mask: str = "auto", lens: str = "none", intrinsics: str = "true",
                  size: tuple[int, int] = (320, 240)) -> tuple[Path, Path]:
    """(ingested dataset, gt_camera_poses.csv) of a synthetic basin run (seed 0, ``size`` pixels); with a ``lens``,
    ingested with its true calibration as a ROS YAML (``intrinsics="true"``) or ``--intrinsics auto``."""
    from nvsaug.dataset import Camera
    from nvsaug.ingest import IngestConfig
    from nvsaug.ingest import main as ingest
    from nvsaug.synth import SynthConfig
    from nvsaug.synth import main as synth

    cache = OUT / "cache"
    tag = (f"basin_{turbidity}_{seconds:g}s" + ("" if size == (320, 240) else f"_{size[0]}x{size[1]}")
           + ("_overlay" if overlay else "") + ("" if lens == "none" else f"_{lens}"))
    run = synth(SynthConfig(scene="basin", seconds=seconds, turbidity=turbidity, seed=0, width=size[0], height=size[1],
                            format="ros1", overlay=overlay, lens=lens), cache / f"{tag}_run", progress=False)
    intr = None
    if lens == "none" and intrinsics == "auto":
        intr, tag = "auto", tag + "_auto"
    elif lens != "none":
        if intrinsics == "true":
            cam = Camera.from_dict(json.loads((Path(run) / "run.json").read_text())["camera"])
            intr = str(ros_camera_info_yaml(cam, Path(run) / "true_camera_info.yaml"))
        else:
            intr = "auto"
        tag += f"_{intrinsics}"
    ds = ingest(IngestConfig(mask=mask, intrinsics=intr), run,
                cache / (f"{tag}_ds" + ("" if mask == "auto" else f"_mask_{mask}")), quiet=True, overwrite=True)
    return Path(ds), Path(run) / "gt_camera_poses.csv"


def fox_dataset() -> tuple[Path, Path, int]:
    from nvsaug.exports import import_transforms

    out = OUT / "cache" / "fox_ds"
    ds, missing = import_transforms(FOX, out, overwrite=True)
    return out, out / "poses.csv", missing


class PeakRSS:
    """Peak resident memory (MB) of this process while the block runs: ``/proc/self/statm`` sampled every 0.2 s
    (Linux; ``None`` elsewhere). COLMAP runs in-process, so this is the recon's memory."""

    def __enter__(self):
        import threading

        self.peak_mb, self._stop = None, threading.Event()
        self._t = threading.Thread(target=self._sample, daemon=True)
        self._t.start()
        return self

    def _sample(self) -> None:
        page = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096
        while True:
            try:
                rss = int(Path("/proc/self/statm").read_text().split()[1]) * page / 2 ** 20
                self.peak_mb = rss if self.peak_mb is None else max(self.peak_mb, rss)
            except (OSError, ValueError, IndexError):
                return
            if self._stop.wait(0.2):
                return

    def __exit__(self, *exc):
        self._stop.set()
        self._t.join()
        return False


def _synthetic_case(name: str, threads: int) -> tuple[Path, Path, object, dict]:
    """(dataset, truth, ReconConfig, extra row fields) of a synthetic case (module doc)."""
    from nvsaug.recon import ReconConfig

    extra = {}
    barrel = "barrel" in name
    base = name.removesuffix("-global")
    turb = "sea" if name.startswith("basin-sea") else "clear"
    t0 = time.perf_counter()
    fisheye = "fisheye" in name
    auto = name.endswith("-auto")
    seconds = {"-60s": 60.0, "-540": 108.0, "-2000": 400.0}.get(base[base.rfind("-"):], 20.0)
    seconds = 44.0 if "-720-220" in name else seconds          # 220 frames at 5 Hz
    ds, truth = synth_dataset(turb, seconds=seconds,
                              overlay="overlay" in name, mask="none" if name.endswith("-nomask") else "auto",
                              lens="fisheye" if fisheye else "barrel" if barrel else "none",
                              intrinsics="auto" if auto else "true",
                              size=(1920, 1080) if "-1080" in name else (1280, 720) if "-720" in name
                              else (320, 240))
    extra["synth_ingest_s"] = round(time.perf_counter() - t0, 1)
    enh = name.split("+")[1] if "+" in name else "none"
    lens_opts = (dict(intrinsics="auto") if "-720" in name else
                 dict(intrinsics="auto", camera_model="OPENCV_FISHEYE")) if auto else {}
    conf = ReconConfig(matcher="sequential", enhance=enh, num_threads=threads,
                       mapper="global" if name.endswith("-global") else "incremental", **lens_opts,
                       **(SMALL_720 if name.endswith("-720-220-small") else {}))
    return ds, truth, conf, extra


def run_case(name: str, threads: int, keep: bool, opts: dict | None = None) -> dict:
    """One case (module doc) with ReconConfig overrides ``opts`` (its row and folder then carry them in the name)."""
    from nvsaug.dataset import read_dataset, read_poses_csv
    from nvsaug.recon import ReconConfig, ReconError, main
    from nvsaug.recon.evaluate import pose_errors, recon_errors, usbl_mean_error

    extra = {}
    barrel = "barrel" in name
    base = name.removesuffix("-global")              # "-global": the same run, pycolmap's global mapper
    if name == "fox":
        ds, truth, missing = fox_dataset()
        conf = ReconConfig(max_image_size=1024, max_num_features=4096, num_threads=threads)
        extra["frames_missing_image"] = missing
    else:
        ds, truth, conf, extra = _synthetic_case(name, threads)
    tag = ",".join(f"{k}={v}" for k, v in (opts or {}).items())
    if opts:
        conf = replace(conf, **opts)
    out = OUT / "recon_runs" / (name + (f"__{tag}" if tag else ""))
    if out.exists() and not keep:
        shutil.rmtree(out)
    base_work = OUT / "recon_runs" / base / "work"
    if name.endswith("-global") and keep and not out.exists() and base_work.is_dir():
        # --keep: start from the incremental case's features and matches (same run, same settings); only the
        # model is redone, and the row's feature / matching times are those of a skipped step
        shutil.copytree(base_work, out / "work", ignore=shutil.ignore_patterns("sparse"))
        extra["features_matches_from"] = str(base_work)
    row = {"case": name + (f" [{tag}]" if tag else ""), "dataset": str(ds), "mapper": conf.mapper,
           "recon_opts": opts or {}, **extra}
    t0 = time.perf_counter()
    with PeakRSS() as mem:
        try:
            main(conf, ds, out)
            row["status"] = "ok"
        except ReconError as e:
            row["status"] = "failed"
            row["error"] = str(e)
    row["wall_s"] = round(time.perf_counter() - t0, 1)
    row["peak_rss_mb"] = mem.peak_mb
    if row["status"] == "ok":
        rep = json.loads((out / "report.json").read_text())
        ali = json.loads((out / "alignment.json").read_text())
        row.update(images=rep["images_used"], registered=rep["registered"],
                   registered_fraction=rep["registered_fraction"], points=rep["points"],
                   reproj_px=rep["mean_reprojection_error_px"], track_length=rep["mean_track_length"],
                   matcher=rep["matcher"], time_s=rep["time_s"], align_scale=ali["scale"],
                   align_inliers=ali["num_inliers"], align_residual=ali["residual_inliers"],
                   truth_error=recon_errors(out, truth))
        if "fisheye" in name or barrel:
            from nvsaug.dataset import Camera

            true_cam = Camera.from_dict(json.loads((Path(truth).parent / "run.json").read_text())["camera"])
            est = read_dataset(out / "dataset").meta.camera
            row["camera"] = {"true": {"model": true_cam.model, "fx": true_cam.fx, "distortion": true_cam.distortion},
                             "recon": {"model": est.model, "fx": est.fx, "distortion": est.distortion}}
        if name != "fox":
            src = read_dataset(ds).poses
            row["usbl_error"] = pose_errors(src, read_poses_csv(truth))
            used = read_poses_csv(out / "dataset" / "poses.csv").images
            row["alignment_floor_m"] = usbl_mean_error(src, read_poses_csv(truth), used)
    else:
        # a failed case still tells how far it got
        st = out / "work" / "state.json"
        if st.is_file():
            s = json.loads(st.read_text())
            row["model_sizes"] = s.get("model", {}).get("model_sizes")
            row["keypoints_mean"] = s.get("features", {}).get("num_keypoints_mean")
            row["verified_pairs"] = s.get("matches", {}).get("num_verified_pairs")
            row["pairs"] = s.get("matches", {}).get("num_pairs")
        row["images"] = len(read_dataset(ds).poses)
    return row


def _fmt(x, spec):
    return "-" if x is None else format(x, spec)


def table(rows: list[dict]) -> str:
    head = ("case", "imgs", "reg", "reproj px", "align rmse", "pos err med", "floor", "rot err med", "USBL pos/rot",
            "feat s", "match s", "map s", "total s", "peak MB")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        if r["status"] != "ok":
            why = (f" ({r['keypoints_mean']:.0f} keypoints/img, {r['verified_pairs']}/{r['pairs']} pairs verified)"
                   if r.get("keypoints_mean") is not None and r.get("verified_pairs") is not None else "")
            lines.append(f"| {r['case']} | {r.get('images', '-')} | FAILED{why} | "
                         + " | ".join(["-"] * (len(head) - 5)) + f" | {r['wall_s']:.0f} | {_fmt(r.get('peak_rss_mb'), '.0f')} |")
            continue
        t, te = r["time_s"], r["truth_error"]
        usbl = r.get("usbl_error")
        u = (f"{usbl['position_m']['median']:.3f} m / {usbl['orientation_deg']['median']:.2f}°" if usbl else "-")
        lines.append(
            f"| {r['case']} | {r['images']} | {r['registered']} ({100 * r['registered_fraction']:.0f} %) | "
            f"{r['reproj_px']:.2f} | {_fmt(r['align_residual']['rmse'], '.4f')} | "
            f"{te['position_m']['median']:.4f} | {_fmt(r.get('alignment_floor_m'), '.4f')} | "
            f"{te['orientation_deg']['median']:.3f}° | {u} | "
            f"{t.get('features', 0):.0f} | {t.get('matches', 0):.0f} | {t.get('model', 0):.0f} | {r['wall_s']:.0f} | "
            f"{_fmt(r.get('peak_rss_mb'), '.0f')} |")
    return "\n".join(lines)


def forward_sea_dataset(scene: str, flight: dict | None = None) -> tuple[Path, Path]:
    """(ingested dataset, gt_camera_poses.csv) of the turbid forward-looking run of ``scene`` (module doc), with
    SynthConfig overrides ``flight`` (``SEED_FLIGHTS``)."""
    from nvsaug.ingest import IngestConfig
    from nvsaug.ingest import main as ingest
    from nvsaug.synth import SynthConfig
    from nvsaug.synth import main as synth

    cache = OUT / "cache"
    flight = flight or {}
    tag = f"{scene}_sea_pitch8_87" + "".join(f"_{k}{v}".replace(" ", "") for k, v in sorted(flight.items()))
    conf = dict(scene=scene, seconds=17.4, turbidity="sea", depth=-1.5, seed=5, width=320, height=240, fps=10.0,
                format="ros1", pitch_deg=8.0) | flight
    run = synth(SynthConfig(**conf), cache / f"{tag}_run", progress=False)
    ds = ingest(IngestConfig(rate=5.0), run, cache / f"{tag}_ds", quiet=True, overwrite=True)
    return Path(ds), Path(run) / "gt_camera_poses.csv"


def scaled_focal_dataset(ds: Path, factor: float) -> Path:
    """A copy of dataset ``ds`` (images linked) whose dataset.json says fx, fy ``factor`` × too long."""
    out = ds.parent / f"{ds.name}_fx{factor:g}"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    for f in ds.iterdir():
        if f.name == "images":
            (out / "images").symlink_to(f.resolve())
        elif f.is_file():
            shutil.copy2(f, out / f.name)
    meta = json.loads((ds / "dataset.json").read_text())
    meta["camera"]["fx"] *= factor
    meta["camera"]["fy"] *= factor
    (out / "dataset.json").write_text(json.dumps(meta))
    return out


def parse_recon_opts(text: str) -> dict:
    """``"max_tries=3,max_track_z=3"`` → ReconConfig overrides (numbers, ``inf``, ``none``, true / false)."""
    from dataclasses import fields

    from nvsaug.recon import ReconConfig

    known = {f.name for f in fields(ReconConfig)}
    out = {}
    for item in filter(None, (x.strip() for x in text.split(","))):
        key, _, val = item.partition("=")
        if key not in known:
            raise SystemExit(f"--recon-opts: unknown ReconConfig field {key!r}")
        out[key] = _option_value(val)
    return out


def _option_value(val: str):
    """``none`` → None, ``true`` / ``false`` → bool, else int, float (``inf`` too) or the text itself."""
    low = val.lower()
    if low in ("none", "true", "false"):
        return None if low == "none" else low == "true"
    for kind in (int, float):
        try:
            return kind(val)
        except ValueError:
            pass
    return val


def run_seeds(name: str, n_seeds: int, threads: int, opts: dict | None = None, max_median_m: float = 0.10,
              max_worst_m: float = 0.25) -> dict:
    """One recon per mapper seed of an outcome case (module doc), with ReconConfig overrides ``opts``; → the case's
    summary with a row per seed."""
    from nvsaug.recon import ReconConfig, ReconError, main
    from nvsaug.recon.evaluate import recon_errors

    ds, truth = forward_sea_dataset(SEED_CASES[name], SEED_FLIGHTS.get(name))
    if name.endswith("-fx1.5"):
        ds = scaled_focal_dataset(ds, 1.5)
    work = OUT / "recon_runs" / name
    shutil.rmtree(work, ignore_errors=True)
    rows = []
    for seed in range(n_seeds):
        out = work / f"seed{seed}"
        if seed:   # the same frames, features and matches: only the model is redone
            shutil.copytree(work / "seed0" / "work", out / "work", ignore=shutil.ignore_patterns("sparse"))
        conf = ReconConfig(**{"enhance": "clahe", "num_threads": threads, "seed": seed, **(opts or {})})
        row = {"seed": seed}
        t0 = time.perf_counter()
        try:
            main(conf, ds, out)
            rep = json.loads((out / "report.json").read_text())
            err = recon_errors(out, truth)["position_m"]
            row.update(status="ok", registered_fraction=rep["registered_fraction"], median_m=err["median"],
                       worst_m=err["max"], tries=rep.get("tries"), focal=rep.get("intrinsics_check"),
                       track=rep.get("track_agreement"), reproj_px=rep["mean_reprojection_error_px"],
                       obs_per_image=rep["mean_observations_per_image"])
            row["within_target"] = err["median"] <= max_median_m and err["max"] <= max_worst_m
        except ReconError as e:
            row.update(status="failed", error=str(e).splitlines()[0][:400], within_target=False, cause=e.cause,
                       verdict=e.numbers.get("verdict", {}).get("cause"),
                       numbers={k: v for k, v in e.numbers.items() if k != "tries"}, tries=e.numbers.get("tries"))
            st = out / "work" / "state.json"
            if st.is_file():
                row["model_sizes"] = json.loads(st.read_text()).get("model", {}).get("model_sizes")
        row["wall_s"] = round(time.perf_counter() - t0, 1)
        print(f"   seed {seed}: {row['status']}" + (f", {100 * row['median_m']:.1f} / {100 * row['worst_m']:.1f} cm"
                                                     if row["status"] == "ok" else f": {row['error'][:160]}"), flush=True)
        rows.append(row)
    ok = [r for r in rows if r["status"] == "ok"]
    return {"case": name, "dataset": str(ds), "status": "seeds", "recon_opts": opts or {}, "seeds": rows, "n": len(rows),
            "passed_checks": len(ok), "within_target": sum(r["within_target"] for r in rows),
            "median_m": float(np.median([r["median_m"] for r in ok])) if ok else None,
            "worst_m": max((r["worst_m"] for r in ok), default=None),
            "wall_s_median": float(np.median([r["wall_s"] for r in rows])),
            "target": {"median_m": max_median_m, "worst_m": max_worst_m}}


def seeds_table(summary: dict) -> str:
    def cm(x):
        return "-" if x is None else f"{100 * x:.1f}"
    lines = [f"{summary['case']}: {summary['passed_checks']}/{summary['n']} passed the checks, "
             f"{summary['within_target']}/{summary['n']} within ≤ {cm(summary['target']['median_m'])} cm median and ≤ "
             f"{cm(summary['target']['worst_m'])} cm worst; of the passed: median {cm(summary['median_m'])} cm, "
             f"worst {cm(summary['worst_m'])} cm; {summary['wall_s_median']:.0f} s per seed (median)",
             "| seed | status | median cm | worst cm | tries | s |", "|---|---|---|---|---|---|"]
    for r in summary["seeds"]:
        tries = len(r["tries"]) if r.get("tries") else 1
        why = r["status"] if r["status"] == "ok" else f"failed: {r['cause']}, verdict {r.get('verdict')}"
        lines.append(f"| {r['seed']} | {why} | "
                     f"{cm(r.get('median_m'))} | {cm(r.get('worst_m'))} | {tries} | {r['wall_s']:.0f} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--keep", action="store_true", help="reuse earlier reconstructions (times then show skips)")
    ap.add_argument("--mapper-seeds", type=int, default=10, help="outcome cases: recons, one per mapper seed")
    ap.add_argument("--recon-opts", default="", help="ReconConfig overrides for every case, e.g. "
                    "max_tries=3,max_track_z=3 or intrinsics_tolerance=inf (every check's numbers, no focal failure)")
    a = ap.parse_args()
    rows = []
    for name in a.cases.split(","):
        if name not in CASES and name not in SEED_CASES:
            raise SystemExit(f"unknown case {name!r}; cases: {', '.join(CASES + list(SEED_CASES))}")
        print(f"== {name}", flush=True)
        if name in SEED_CASES:
            rows.append(run_seeds(name, a.mapper_seeds, a.threads, parse_recon_opts(a.recon_opts)))
            print(seeds_table(rows[-1]))
            continue
        rows.append(run_case(name, a.threads, a.keep, parse_recon_opts(a.recon_opts)))
        if rows[-1]["status"] != "ok":
            print(f"   failed: {rows[-1]['error']}")
    OUT.mkdir(parents=True, exist_ok=True)
    from nvsaug.files import atomic_write_json

    prev = json.loads((OUT / "recon.json").read_text()).get("cases", []) if (OUT / "recon.json").is_file() else []
    ran = {r["case"] for r in rows}
    rows_all = [r for r in prev if r.get("case") not in ran] + rows      # other cases keep their last result
    atomic_write_json(OUT / "recon.json", {"cases": rows_all, "threads": a.threads,
                                           "note": "errors: position in metres (fox: transforms.json units), "
                                                   "orientation in degrees; times in seconds, wall clock"})
    print(table([r for r in rows if r["status"] != "seeds"]))
    print(f"wrote {OUT / 'recon.json'}")


if __name__ == "__main__":
    main()
