"""End-to-end tests of ``nvsaug recon`` on the ingested synthetic clear basin run (320x240).

One reconstruction (40 evenly spaced frames, exhaustive matching) is shared by the session; the other
tests reuse its cache (a copy of RECON/work) or fail before SfM, so the file stays well under 90 s.
"""

from __future__ import annotations

import json
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from nvsaug.dataset import (DatasetMeta, read_dataset, read_poses_csv, write_dataset_files,
                            write_image, write_poses_csv)
from nvsaug.recon import ReconConfig, ReconError, main, read_points_ply
from nvsaug.recon.evaluate import pose_errors, recon_errors, usbl_mean_error

MAX_IMAGES = 40


def _conf(**kw) -> ReconConfig:
    return ReconConfig(max_images=MAX_IMAGES, num_threads=2, **kw)


@pytest.fixture(scope="session")
def recon_basin_dataset(request, tmp_path_factory) -> Path:
    """The ingest stage's ``basin_dataset`` fixture (falls back to ingesting ``synth_basin_run``)."""
    try:
        return Path(request.getfixturevalue("basin_dataset"))
    except pytest.FixtureLookupError:
        from nvsaug.ingest import IngestConfig
        from nvsaug.ingest import main as ingest

        run = request.getfixturevalue("synth_basin_run")
        return Path(ingest(IngestConfig(), run, tmp_path_factory.mktemp("recon_ingest") / "basin"))


@pytest.fixture(scope="session")
def basin_truth(recon_basin_dataset) -> Path:
    ds = read_dataset(recon_basin_dataset)
    for key in ("source_run", "run"):
        p = ds.meta.provenance.get(key)
        if p and (Path(p) / "gt_camera_poses.csv").is_file():
            return Path(p) / "gt_camera_poses.csv"
    pytest.fail(f"no gt_camera_poses.csv next to the source run of {recon_basin_dataset} (provenance "
                f"{ds.meta.provenance})")


@pytest.fixture(scope="session")
def recon_basin(recon_basin_dataset, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("recon") / "basin"
    return main(_conf(), recon_basin_dataset, out)


def _copy_recon(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, symlinks=True)
    return dst


# ------------------------------------------------------------------------------- the reconstruction


def test_registers_and_writes_outputs(recon_basin, recon_basin_dataset):
    import pycolmap

    rep = json.loads((recon_basin / "report.json").read_text())
    assert rep["images_used"] == MAX_IMAGES
    assert rep["registered"] >= 0.95 * MAX_IMAGES
    assert rep["mean_reprojection_error_px"] < 1.0
    assert rep["points"] > 300 and rep["mean_track_length"] > 2.5
    assert set(rep["time_s"]) >= {"prepare", "features", "matches", "model", "align", "prior_ba", "export"}
    pba = rep["prior_ba"]   # the adjustment with the dataset's poses as priors ran, in two stages, on every image
    assert [st["sigma_scale"] for st in pba["stages"]] == [0.25, 1.0] and pba["images"] == rep["registered"]
    assert pba["after"]["vs_compass_deg"]["median"] < 1.0 and pba["reprojection_px"][1] < 1.0

    src = read_dataset(recon_basin_dataset)
    out = read_dataset(recon_basin / "dataset")
    assert out.meta.kind == "camera" and out.meta.camera == src.meta.camera
    assert np.allclose(out.meta.T_body_camera, src.meta.T_body_camera)
    assert len(out.poses) == rep["registered"]
    assert out.load_image(out.poses.images[0]).shape == (240, 320, 3)  # symlinked source image
    assert list(out.poses.t_ns) == sorted(out.poses.t_ns)

    # the COLMAP model is in the world frame: its centres are the dataset's
    rec = pycolmap.Reconstruction(str(recon_basin / "sparse"))
    assert rec.num_reg_images() == rep["registered"]
    idx = out.poses.index()
    for iid in list(rec.reg_image_ids())[:5]:
        im = rec.images[iid]
        assert np.allclose(im.projection_center(), out.poses.positions[idx[im.name]], atol=1e-6)

    ali = json.loads((recon_basin / "alignment.json").read_text())
    assert ali["num_inliers"] >= 0.9 * rep["registered"]
    assert {"rmse", "median", "max"} <= set(ali["residual_inliers"])
    # residuals to poses.csv are at the level of the USBL noise (0.15 m per axis), far from metres
    assert ali["residual_inliers"]["median"] < 0.3

    xyz, rgb = read_points_ply(recon_basin / "points3D.ply")
    assert len(xyz) == rep["points"] and rgb.dtype == np.uint8
    d = np.linalg.norm(xyz[:, None, :] - out.poses.positions[None, ::5, :], axis=2).min(axis=1)
    assert 0.3 < np.median(d) < 8.0  # structure a few metres in front of the cameras, in metres


def test_aligned_poses_beat_the_usbl(recon_basin, recon_basin_dataset, basin_truth):
    """Aligned SfM poses against the true camera poses, compared with the dataset's USBL/compass poses.

    The centre error cannot go below the mean USBL error of the run (the only source of x, y): that
    floor is measured and the SfM result must be within 2.5 cm of it and well below the USBL noise.
    """
    err = recon_errors(recon_basin, basin_truth)
    truth = read_poses_csv(basin_truth)
    src = read_dataset(recon_basin_dataset).poses
    used = read_poses_csv(recon_basin / "dataset" / "poses.csv").images
    usbl = pose_errors(src.subset([src.index()[n] for n in used]), truth)
    floor = usbl_mean_error(src, truth, used)
    print(f"\nrecon vs truth: {err}\nusbl vs truth: {usbl}\nusbl mean error (alignment floor): {floor:.3f} m")
    assert err["num_images"] >= 0.95 * MAX_IMAGES
    assert err["orientation_deg"]["median"] < 0.5
    assert err["orientation_deg"]["median"] < usbl["orientation_deg"]["median"]
    assert err["position_m"]["median"] < 0.7 * usbl["position_m"]["median"]
    assert err["position_m"]["median"] < max(0.05, floor + 0.025)


def test_rerun_skips_finished_work(recon_basin, recon_basin_dataset, tmp_path):
    out = _copy_recon(recon_basin, tmp_path / "r")
    before = (out / "report.json").read_text()
    t0 = time.perf_counter()
    main(_conf(), recon_basin_dataset, out)
    assert time.perf_counter() - t0 < 10.0
    assert (out / "report.json").read_text() == before  # up to date: nothing rewritten
    # a changed threshold (with --overwrite) re-evaluates the cached model without extracting or matching again
    from nvsaug.stage import StageError

    with pytest.raises(StageError, match="--overwrite"):
        main(_conf(min_registered=0.6), recon_basin_dataset, out)
    assert (out / "report.json").read_text() == before
    main(_conf(min_registered=0.6), recon_basin_dataset, out, overwrite=True)
    rep = json.loads((out / "report.json").read_text())
    assert rep["steps"]["features"]["skipped"] and rep["steps"]["matches"]["skipped"]
    assert rep["steps"]["model"]["skipped"] and rep["config"]["min_registered"] == 0.6


def test_prior_weighted_adjustment_can_be_turned_off(recon_basin, recon_basin_dataset, basin_truth, tmp_path):
    """``prior_ba=False`` exports the aligned mapper model as it is (the cached model, no adjustment): the same
    images at poses centimetres from the adjusted ones, with orientations further from the truth (on this clear
    run the compass priors halve the rotation error: 0.18° → 0.09° on the 100-frame benchmark case)."""
    out = _copy_recon(recon_basin, tmp_path / "r")
    main(_conf(prior_ba=False), recon_basin_dataset, out, overwrite=True)
    rep = json.loads((out / "report.json").read_text())
    assert rep["prior_ba"] is None and rep["steps"]["model"]["skipped"]
    on, off = recon_errors(recon_basin, basin_truth), recon_errors(out, basin_truth)
    assert on["num_images"] == off["num_images"]
    a, b = read_poses_csv(recon_basin / "dataset" / "poses.csv"), read_poses_csv(out / "dataset" / "poses.csv")
    moved = np.linalg.norm(a.positions - b.positions, axis=1)
    assert 1e-4 < np.median(moved) < 0.05, moved
    assert on["orientation_deg"]["median"] < off["orientation_deg"]["median"], (on, off)


def test_global_mapper_reuses_the_matches(recon_basin, recon_basin_dataset, basin_truth, tmp_path):
    """``mapper="global"`` (pycolmap's global SfM) maps the cached matches again, as accurately as the incremental
    mapper (the same bounds as :func:`test_aligned_poses_beat_the_usbl`); back to incremental finds its model."""
    out = _copy_recon(recon_basin, tmp_path / "r")
    main(_conf(mapper="global"), recon_basin_dataset, out, overwrite=True)
    rep = json.loads((out / "report.json").read_text())
    assert rep["steps"]["features"]["skipped"] and rep["steps"]["matches"]["skipped"]
    assert rep["steps"]["model"]["mapper"] == "global" and not rep["steps"]["model"].get("skipped")
    assert rep["registered"] >= 0.95 * MAX_IMAGES and rep["mean_reprojection_error_px"] < 1.0
    err = recon_errors(out, basin_truth)
    src = read_dataset(recon_basin_dataset).poses
    floor = usbl_mean_error(src, read_poses_csv(basin_truth), read_poses_csv(out / "dataset" / "poses.csv").images)
    assert err["orientation_deg"]["median"] < 0.5
    assert err["position_m"]["median"] < max(0.05, floor + 0.025)
    with pytest.raises(Exception, match="--use-priors needs the incremental mapper"):
        main(_conf(mapper="global", use_priors=True), recon_basin_dataset, out, overwrite=True)


def test_failure_leaves_previous_outputs_untouched(recon_basin, recon_basin_dataset, tmp_path):
    out = _copy_recon(recon_basin, tmp_path / "r")
    before = {p: (out / p).read_bytes() for p in ("report.json", "alignment.json", "points3D.ply")}
    with pytest.raises(ReconError, match="alignment to poses.csv failed"):
        main(_conf(align_max_error=1e-4), recon_basin_dataset, out, overwrite=True)
    assert {p: (out / p).read_bytes() for p in before} == before
    assert not list(out.glob(".staging*"))


def test_cli_reports_and_fails_cleanly(recon_basin, recon_basin_dataset, tmp_path):
    from typer.testing import CliRunner

    from nvsaug.cli import app

    out = _copy_recon(recon_basin, tmp_path / "r")
    res = CliRunner().invoke(app, ["recon", str(recon_basin_dataset), "--out", str(out),
                                   "--max-images", str(MAX_IMAGES), "--threads", "2"])
    assert res.exit_code == 0, res.output
    assert "registered" in res.output and "align rmse" in res.output
    res = CliRunner().invoke(app, ["recon", str(recon_basin_dataset), "--out", str(tmp_path / "x"),
                                   "--max-images", "3"])
    said = " ".join(res.output.split())  # rich wraps long lines at the terminal width
    assert res.exit_code == 2 and "recon failed" in said and "only 3 image(s)" in said
    assert not (tmp_path / "x" / "report.json").exists()


# ------------------------------------------------------------------------------- bad input (before SfM)


def _derived(src_root: Path, dst: Path, names: list[str], mutate=None, camera=None) -> Path:
    """A dataset with a subset of the source frames (symlinked; ``mutate(name, rgb)`` may rewrite one)."""
    src = read_dataset(src_root)
    idx = src.poses.index()
    for n in names:
        img = src.load_image(n)
        new = mutate(n, img) if mutate else None
        if new is None:
            (dst / "images").mkdir(parents=True, exist_ok=True)
            (dst / "images" / n).symlink_to(src.image_path(n).resolve())
        else:
            write_image(dst / "images" / n, new)
    meta = DatasetMeta(src.meta.name + "-t", "camera", camera or src.meta.camera, src.meta.T_body_camera)
    write_dataset_files(dst, meta, src.poses.subset([idx[n] for n in names]))
    return dst


def test_too_few_images(recon_basin_dataset, tmp_path):
    names = read_dataset(recon_basin_dataset).poses.images[:3]
    ds = _derived(recon_basin_dataset, tmp_path / "d", names)
    with pytest.raises(ReconError, match="only 3 image"):
        main(_conf(), ds, tmp_path / "out")
    assert not any((tmp_path / "out" / p).exists() for p in ("report.json", "sparse", "dataset", "points3D.ply"))


def test_blank_and_duplicated_frames_are_named(recon_basin_dataset, tmp_path):
    names = read_dataset(recon_basin_dataset).poses.images[:12]
    src = read_dataset(recon_basin_dataset)
    dup = src.load_image(names[6])

    def mutate(n, img):
        if n == names[3]:
            return np.zeros_like(img)
        if n == names[7]:
            return dup
        return None

    ds = _derived(recon_basin_dataset, tmp_path / "d", names, mutate)
    with pytest.raises(ReconError) as e:
        main(_conf(), ds, tmp_path / "out")
    msg = str(e.value)
    assert f"{names[3]} (all-black)" in msg and f"{names[7]} = {names[6]}" in msg and "--drop-bad-frames" in msg
    assert not (tmp_path / "out" / "report.json").exists()


def test_intrinsics_of_another_resolution(recon_basin_dataset, tmp_path):
    src = read_dataset(recon_basin_dataset)
    from nvsaug.dataset import DatasetError

    ds = _derived(recon_basin_dataset, tmp_path / "d", src.poses.images[:8], camera=src.meta.camera.scaled(640, 480))
    with pytest.raises(DatasetError, match="320x240 but the camera is 640x480"):
        main(_conf(), ds, tmp_path / "out")


def test_wrong_focal_length_is_detected(recon_basin_dataset, tmp_path):
    """A focal length 1.5x too long still registers, but bundle adjustment with a free focal pulls it back and fits
    the images clearly better; the error names both causes, and ``--intrinsics-tolerance inf`` keeps the fx."""
    from dataclasses import replace

    from typer.testing import CliRunner

    from nvsaug.cli import app

    src = read_dataset(recon_basin_dataset)
    cam = replace(src.meta.camera, fx=src.meta.camera.fx * 1.5, fy=src.meta.camera.fy * 1.5)
    ds = _derived(recon_basin_dataset, tmp_path / "d", src.poses.images, camera=cam)
    with pytest.raises(ReconError) as e:
        main(ReconConfig(max_images=16, num_threads=2, max_tries=1), ds, tmp_path / "out")
    m = re.search(r"camera.fx = .* does not fit the images: .* moves it to (\d+\.\d) px .* and the mean reprojection "
                  r"error from (\d+\.\d+) to (\d+\.\d+) px \(-\d+ %\)\. Either the intrinsics are wrong .*"
                  r"--refine-intrinsics or --intrinsics auto\. Or the model is weak \(\d+ observations per image.*"
                  r"--use-priors; .*--intrinsics-tolerance inf \[1 mapper try \(seeds 0–0\) failed: focal; likely "
                  r"cause: ambiguous focal \(one try cannot tell .*--max-tries 3 or more\)\]$", str(e.value))
    assert m, str(e.value)
    assert float(m.group(1)) == pytest.approx(src.meta.camera.fx, rel=0.05)  # back to the true focal length
    assert 1 - float(m.group(3)) / float(m.group(2)) > 0.05  # and a clearly better fit (measured: -9 %)
    assert not (tmp_path / "out" / "report.json").exists()
    # three mapper tries: each free focal length goes back to the same value, so the verdict is the calibration
    with pytest.raises(ReconError) as e3:
        main(ReconConfig(max_images=16, num_threads=2, max_tries=3), ds, tmp_path / "out")
    v = e3.value.numbers["verdict"]
    assert e3.value.cause == v["cause"] == "wrong_calibration", v
    assert len(v["numbers"]["focal_ratios"]) == 3 and v["numbers"]["focal_ratio_spread"] <= 0.05
    assert v["numbers"]["fx_estimate_ratio"] == pytest.approx(1 / 1.5, rel=0.05)
    assert "3 mapper tries (seeds 0–2) failed: focal, focal, focal; likely cause: wrong calibration" in str(e3.value)
    # the user who trusts this calibration turns the check off: the run completes with the given fx, and the report
    # still says how far a free focal length would move
    res = CliRunner().invoke(app, ["recon", str(ds), "--out", str(tmp_path / "kept"), "--max-images", "16",
                                   "--threads", "2", "--intrinsics-tolerance", "inf"])
    assert res.exit_code == 0, res.output
    rep = json.loads((tmp_path / "kept" / "report.json").read_text())
    assert rep["intrinsics"]["colmap_params"][0] == pytest.approx(cam.fx)
    assert rep["intrinsics_check"]["ratio"] < 0.85 and rep["intrinsics_check"]["reproj_gain"] > 0.05


def test_true_focal_length_gains_little_when_freed(recon_basin, recon_basin_dataset, tmp_path):
    """The reference the error gives: with the true fx a free focal length barely moves and barely fits better
    (the wrong fx above: -9 %); a tolerance must be positive."""
    fc = json.loads((recon_basin / "report.json").read_text())["intrinsics_check"]
    assert abs(fc["ratio"] - 1) < 0.05 and 0 <= fc["reproj_gain"] < 0.02, fc
    with pytest.raises(ValueError, match="intrinsics-tolerance must be above 0"):
        main(ReconConfig(intrinsics_tolerance=0.0), recon_basin_dataset, tmp_path / "o2")


def test_a_focal_length_the_run_does_not_determine_is_kept_with_a_warning(recon_basin, recon_basin_dataset, tmp_path):
    """The focal check fails a model only when a free focal length moves beyond the tolerance *and* fits clearly
    better (``intrinsics_min_gain``, 5 %; a wrong fx here: −9 %). With a tolerance below the true fx's own drift
    on this clear run, the drift comes with a gain under 2 %: the model is kept and the report warns that the run
    does not confirm the calibration; with no gain required the same drift fails the run, as before."""
    fc = json.loads((recon_basin / "report.json").read_text())["intrinsics_check"]
    tol = max(abs(fc["ratio"] - 1) / 2, 1e-6)
    out = _copy_recon(recon_basin, tmp_path / "r")
    main(_conf(intrinsics_tolerance=tol), recon_basin_dataset, out, overwrite=True)
    rep = json.loads((out / "report.json").read_text())
    assert rep["intrinsics_check"]["undetermined"] and rep["intrinsics_check"]["reproj_gain"] < 0.02
    assert any("does not determine the focal length" in w for w in rep["warnings"]), rep["warnings"]
    with pytest.raises(ReconError, match="does not fit the images"):
        main(_conf(intrinsics_tolerance=tol, intrinsics_min_gain=0.0, max_tries=1), recon_basin_dataset,
             tmp_path / "r2")


def _mean_inliers(work: Path) -> float:
    import pycolmap

    with pycolmap.Database.open(work / "database.db") as d:
        _, geoms = d.read_two_view_geometries()
    return float(np.mean([len(g.inlier_matches) for g in geoms if len(g.inlier_matches) >= 15]))


def test_guided_matching_matches_the_cached_features_again_with_more_inliers(recon_basin, recon_basin_dataset,
                                                                             tmp_path):
    """``--guided-matching``: the features are reused, the pairs matched again under their verified geometry, with
    more inliers per pair than the ratio test kept (on the turbid run of benchmarks/recon.py: 25 → 58 median)."""
    out = main(_conf(guided_matching=True), recon_basin_dataset, _copy_recon(recon_basin, tmp_path / "g"),
               overwrite=True)
    rep = json.loads((out / "report.json").read_text())
    assert rep["steps"]["features"]["skipped"] and not rep["steps"]["matches"].get("skipped")
    assert _mean_inliers(out / "work") > 1.2 * _mean_inliers(recon_basin / "work")
    assert rep["registered"] >= 0.95 * MAX_IMAGES


def test_a_run_the_mapper_cannot_initialise_is_mapped_from_the_track(recon_basin, recon_basin_dataset, basin_truth,
                                                                   tmp_path, monkeypatch):
    """The mapper's model cut to its first 2 frames (what a failed initial pair leaves on the turbid run): recon maps
    the run from the track instead (every image at its dataset pose, points triangulated from the cached matches,
    adjusted with the priors). That model registers the run, and is as close to the truth as the mapper's test asks
    (well below the USBL's error, near the alignment floor); the report says where it came from and why. With
    ``track_seed`` off the same run fails on the registered share, as before."""
    import nvsaug.recon.pipeline as pl

    mapper = pl._step_model

    def first_two_frames(*args):
        models, info = mapper(*args)
        rec = models[0]
        for iid in sorted(rec.reg_image_ids())[2:]:
            rec.deregister_frame(rec.images[iid].frame_id)
        return [rec], info

    monkeypatch.setattr(pl, "_step_model", first_two_frames)
    with pytest.raises(ReconError, match="registered in the largest model") as e:
        main(_conf(max_tries=1, track_seed=False), recon_basin_dataset, _copy_recon(recon_basin, tmp_path / "off"),
             overwrite=True)
    assert e.value.cause == "few_matches"
    # no model at all: the error gives the features and verified pairs behind it
    monkeypatch.setattr(pl, "_step_model", lambda *args: ([], mapper(*args)[1]))
    with pytest.raises(ReconError, match=r"no initial image pair .*SIFT keypoints per image, \d+ of \d+ pairs verified"):
        main(_conf(max_tries=1, track_seed=False), recon_basin_dataset, _copy_recon(recon_basin, tmp_path / "none"),
             overwrite=True)
    monkeypatch.setattr(pl, "_step_model", first_two_frames)

    out = main(_conf(max_tries=1), recon_basin_dataset, _copy_recon(recon_basin, tmp_path / "r"), overwrite=True)
    rep = json.loads((out / "report.json").read_text())
    assert [(t["passed"], t["source"]) for t in rep["tries"]] == [(True, "track_seeded")]
    model = rep["steps"]["model"]
    assert model["mapper_failure"]["cause"] == "few_matches" and model["mapper_failure"]["numbers"]["registered"] == 2
    assert len(model["track_seeded"]["rounds"]) == 3 and "track_seed" in rep["time_s"]
    err = recon_errors(out, basin_truth)
    src = read_dataset(recon_basin_dataset).poses
    truth = read_poses_csv(basin_truth)
    used = read_poses_csv(out / "dataset" / "poses.csv").images
    usbl = pose_errors(src.subset([src.index()[n] for n in used]), truth)
    floor = usbl_mean_error(src, truth, used)
    assert err["num_images"] >= 0.95 * MAX_IMAGES, err
    assert err["position_m"]["median"] < 0.7 * usbl["position_m"]["median"], (err, usbl)
    assert err["position_m"]["median"] < max(0.05, floor + 0.025), (err, floor)
    assert err["orientation_deg"]["median"] < usbl["orientation_deg"]["median"], (err, usbl)

    # a seeded model that registers too little fails with the mapper's cause and both figures in one message
    import functools

    import nvsaug.recon.seeded as seeded

    monkeypatch.setattr(seeded, "SeededConfig", functools.partial(seeded.SeededConfig, min_points=10 ** 6))
    with pytest.raises(ReconError, match=r"registered in the largest model.*mapped from the track, only 0/40") as e:
        main(_conf(max_tries=1), recon_basin_dataset, _copy_recon(recon_basin, tmp_path / "few"), overwrite=True)
    assert e.value.cause == "few_matches" and e.value.numbers["track_seeded"]["registered"] == 0


def test_model_that_disagrees_with_the_track_is_rejected_and_every_try_reported(recon_basin, recon_basin_dataset,
                                                                                tmp_path):
    """The track bent by up to 0.6 m in depth (a shape no similarity maps the model onto): with --max-track-z the
    model is rejected on each try, the error counts the tries and names a distorted model; the straight run passes
    on its first try, and its report lists that try and the track agreement (about 1 σ)."""
    from nvsaug.dataset import Poses

    rep = json.loads((recon_basin / "report.json").read_text())
    assert [t["passed"] for t in rep["tries"]] == [True] and rep["tries"][0]["seed"] == 0
    assert rep["track_agreement"]["median_z"] < 3.0, rep["track_agreement"]

    src = read_dataset(recon_basin_dataset)
    names = src.poses.images[:16]
    ds = _derived(recon_basin_dataset, tmp_path / "d", names)
    p = read_poses_csv(ds / "poses.csv")
    x = p.positions[:, 0]
    u = (x - x.min()) / max(np.ptp(x), 1e-9)
    bent = p.positions.copy()
    bent[:, 2] += 2.4 * u * (1 - u)                                   # 0.6 m at the middle of the track
    write_poses_csv(ds / "poses.csv", Poses(p.images, p.t_ns, bent, p.quats))
    with pytest.raises(ReconError) as e:
        main(ReconConfig(max_images=16, num_threads=2, max_tries=2, max_track_z=3.0), ds, tmp_path / "out")
    v = e.value.numbers["verdict"]
    assert v["cause"] == "distorted_model" and v["numbers"]["causes"] == ["track", "track"], v
    assert [t["seed"] for t in e.value.numbers["tries"]] == [0, 1]
    assert "2 mapper tries (seeds 0–1) failed: track, track; likely cause: distorted model" in str(e.value)
    assert not (tmp_path / "out" / "report.json").exists()
