"""Unit tests of the recon stage's pure parts (no SfM): enhancement, checks, pairs, alignment, files."""

from __future__ import annotations

import numpy as np
import pycolmap
import pytest

from nvsaug.dataset import Camera, DatasetError, DatasetMeta, Poses, read_dataset, write_dataset_files, write_image
from nvsaug.geometry import Sim3, look_at, quat_from_axis_angle, quat_to_matrix, T_to_pose
from nvsaug.recon.align import AlignmentError, align_centres
from nvsaug.recon.checks import check_frames
from nvsaug.recon.enhance import clahe_luminance, enhance, gray_world
from nvsaug.recon.pairs import exhaustive_pairs, loop_pairs, sequential_pairs
from nvsaug.errors import ConfigError
from nvsaug.recon.pipeline import (ReconConfig, _camera_from_colmap, _colmap_camera, _ply_bytes, read_points_ply,
                                    resolve_mapper, select_images)


def _texture(h=48, w=64, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.random((h, w, 3)) * 255).astype(np.uint8)


# ---------------------------------------------------------------------------------- enhancement


def test_gray_world_equalises_channel_means():
    img = _texture().astype(np.float32)
    img *= np.array([0.3, 0.8, 1.0])  # blue-green cast of water
    out = gray_world(img.astype(np.uint8))
    m = out.reshape(-1, 3).mean(0)
    assert out.dtype == np.uint8 and out.shape == img.shape
    assert np.ptp(m) < 2.0, m
    assert np.ptp(img.reshape(-1, 3).mean(0)) > 50


def test_clahe_raises_local_contrast_and_keeps_shape():
    rng = np.random.default_rng(1)
    low = (120 + 10 * rng.random((96, 128, 3))).astype(np.uint8)  # hazy, low contrast
    out = clahe_luminance(low, clip_limit=4.0)
    assert out.shape == low.shape and out.dtype == np.uint8
    assert out.astype(float).std() > 1.5 * low.astype(float).std()
    assert enhance(low, "none") is low
    with pytest.raises(ValueError, match="enhance must be one of"):
        enhance(low, "sharpen")


# ---------------------------------------------------------------------------------- pairs


def test_sequential_pairs_window_and_quadratic():
    assert sequential_pairs(5, 2, quadratic=False) == {(0, 1), (0, 2), (1, 2), (1, 3), (2, 3), (2, 4), (3, 4)}
    q = sequential_pairs(20, 2, quadratic=True)
    assert (0, 4) in q and (0, 8) in q and (0, 16) in q and (0, 3) not in q and (0, 5) not in q
    assert len(exhaustive_pairs(6)) == 15


def test_loop_pairs_close_lawnmower_laps_and_gate_on_heading():
    # lap 1 goes east at y=0, lap 2 comes back west at y=0.5; all cameras look north (+y)
    x = np.arange(10, dtype=float)
    pos = np.concatenate([np.stack([x, 0 * x, 0 * x], 1), np.stack([x[::-1], 0 * x + 0.5, 0 * x], 1)])
    north = T_to_pose(look_at(np.zeros(3), np.array([0.0, 1.0, 0.0])))[1]
    quats = np.repeat(north[None], 20, axis=0)
    pairs = loop_pairs(pos, quats, neighbors=1, min_index_gap=2)
    # frame i of lap 1 (x=i) pairs with frame 19-i of lap 2 (same x), except at the turn (9, 10)
    for i in range(9):
        assert (i, 19 - i) in pairs, i
    assert all(abs(i - j) > 2 for i, j in pairs)
    # cameras of lap 2 facing south: no pair across the laps
    south = T_to_pose(look_at(np.zeros(3), np.array([0.0, -1.0, 0.0])))[1]
    quats[10:] = south
    assert not any(i < 10 <= j for i, j in loop_pairs(pos, quats, neighbors=1, min_index_gap=2))
    assert not loop_pairs(pos, np.repeat(north[None], 20, 0), neighbors=3, min_index_gap=2, max_distance=0.3)


# ---------------------------------------------------------------------------------- alignment


def test_align_centres_recovers_sim3_and_flags_outliers():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(40, 3)) * np.array([3.0, 2.0, 0.5])
    truth = Sim3(2.5, quat_to_matrix(quat_from_axis_angle([0.2, 0.3, 1.0], 1.1)), np.array([10.0, -4.0, 2.0]))
    tgt = truth.apply(src) + rng.normal(scale=0.05, size=src.shape)
    tgt[:4] += np.array([5.0, 0.0, 0.0])  # four gross USBL outliers
    names = [f"{i}.png" for i in range(40)]
    ali = align_centres(names, src, tgt)
    assert abs(ali.sim.scale - 2.5) < 0.02
    assert np.abs(ali.sim.R - truth.R).max() < 0.01
    assert np.linalg.norm(ali.sim.t - truth.t) < 0.1
    assert not ali.inliers[:4].any() and ali.inliers[4:].mean() > 0.9
    j = ali.to_json()
    assert j["num_inliers"] == ali.num_inliers and set(j["outliers"]) >= set(names[:4])
    assert j["residual_inliers"]["median"] < 0.15
    # fixed threshold in target units
    assert align_centres(names, src, tgt, max_error=0.3).inliers[:4].sum() == 0


def test_align_centres_errors():
    rng = np.random.default_rng(1)
    line = np.stack([np.linspace(0, 5, 10), np.zeros(10), np.zeros(10)], 1)
    with pytest.raises(AlignmentError, match="one line"):
        align_centres([str(i) for i in range(10)], line + rng.normal(size=line.shape), line)
    with pytest.raises(AlignmentError, match="at least 3"):
        align_centres(["a", "b"], np.zeros((2, 3)), np.ones((2, 3)))
    src = rng.normal(size=(20, 3))
    tgt = rng.normal(size=(20, 3)) * 10  # unrelated: no consistent similarity
    with pytest.raises(AlignmentError):
        align_centres([str(i) for i in range(20)], src, tgt, max_error=0.05)


def test_a_model_running_against_the_track_is_an_alignment_error():
    """Centres that fit the track only turned 180° against the orientations (a folded or mirrored model) give
    a negative scale once rotated as the orientations say: an AlignmentError (recon then tries another mapper
    seed), not a solver crash on log(scale)."""
    from nvsaug.recon.align import align_poses

    t = np.linspace(0, 2 * np.pi, 30)
    tgt = np.stack([3 * np.cos(t), 2 * np.sin(2 * t), np.full_like(t, -2.0)], 1)    # a planar figure-eight
    src = 2 * tgt.mean(0) - tgt                     # the track reflected through its centre: a 180° turn in-plane
    quats = np.tile([1.0, 0.0, 0.0, 0.0], (30, 1))  # orientations that say no turn
    names = [str(i) for i in range(30)]
    assert align_centres(names, src, tgt).num_inliers == 30     # the centres alone fit (turned by 180°)
    with pytest.raises(AlignmentError, match="runs against the track"):
        align_poses(names, src, tgt, quats, quats)


# ---------------------------------------------------------------------------------- frame checks


def _write_small_dataset(root, frames: list[np.ndarray], cam: Camera | None = None):
    h, w = frames[0].shape[:2]
    cam = cam or Camera(w, h, 50.0, 50.0, w / 2 - 0.5, h / 2 - 0.5)
    names = [f"{i:03d}.png" for i in range(len(frames))]
    for n, f in zip(names, frames):
        write_image(root / "images" / n, f)
    poses = Poses(names, np.arange(len(names)) * 10**8, np.zeros((len(names), 3)),
                  np.tile([1.0, 0, 0, 0], (len(names), 1)))
    write_dataset_files(root, DatasetMeta("t", "camera", cam), poses)
    return read_dataset(root)


def test_check_frames_finds_blank_and_duplicates(tmp_path):
    frames = [_texture(seed=i) for i in range(6)]
    frames[2] = np.zeros_like(frames[2])           # all-black
    frames[4] = frames[3].copy()                   # frozen stream: consecutive duplicate
    frames[5] = frames[0].copy()                   # exact duplicate later in the run
    ds = _write_small_dataset(tmp_path / "d", frames)
    chk = check_frames(ds, ds.poses.images)
    assert chk.blank == {"002.png": "all-black"}
    assert ("003.png", "004.png") in chk.duplicates and ("000.png", "005.png") in chk.duplicates
    assert chk.bad_names() == {"002.png", "004.png", "005.png"}
    msg = chk.describe()
    assert "002.png (all-black)" in msg and "004.png = 003.png" in msg


def test_check_frames_rejects_intrinsics_of_another_resolution(tmp_path):
    frames = [_texture(seed=i) for i in range(3)]
    ds = _write_small_dataset(tmp_path / "d", frames, Camera(128, 96, 50, 50, 63.5, 47.5))
    with pytest.raises(DatasetError, match=r"64x48 but the camera is 128x96"):
        check_frames(ds, ds.poses.images)


def test_select_images_run_order_and_even_subsample(tmp_path):
    ds = _write_small_dataset(tmp_path / "d", [_texture(seed=i) for i in range(10)])
    assert select_images(ds, None) == ds.poses.images
    assert select_images(ds, 4) == ["000.png", "003.png", "006.png", "009.png"]


# ---------------------------------------------------------------------------------- files / conventions


def test_colmap_camera_pixel_convention_round_trip():
    cam = Camera(320, 240, 300.0, 301.0, 159.5, 119.5)
    model, params = _colmap_camera(cam)
    assert model == "PINHOLE" and [float(v) for v in params.split(",")] == [300.0, 301.0, 160.0, 120.0]
    cam2 = Camera(320, 240, 300.0, 301.0, 159.5, 119.5, [0.1, -0.01, 0.0, 0.001])
    model, params = _colmap_camera(cam2)
    assert model == "OPENCV" and len(params.split(",")) == 8

    class _C:  # the two attributes of a pycolmap.Camera that are read
        def __init__(self, name, p):
            self.model = type("M", (), {"name": name})()
            self.params = np.array(p)

    back = _camera_from_colmap(_C(model, [float(v) for v in params.split(",")]), cam2)
    assert (back.cx, back.cy, back.distortion) == (159.5, 119.5, [0.1, -0.01, 0.0, 0.001])


def test_ply_round_trip(tmp_path):
    xyz = np.array([[1.0, 2.0, 3.0], [-1.5, 0.25, 9.0]])
    rgb = np.array([[255, 0, 10], [1, 2, 3]], dtype=np.uint8)
    p = tmp_path / "p.ply"
    p.write_bytes(_ply_bytes(xyz, rgb))
    x2, c2 = read_points_ply(p)
    assert np.allclose(x2, xyz) and (c2 == rgb).all()
    import open3d as o3d

    pc = o3d.io.read_point_cloud(str(p))
    assert np.allclose(np.asarray(pc.points), xyz) and np.allclose(np.asarray(pc.colors) * 255, rgb)


def test_global_ba_ratio_must_let_the_model_grow():
    from nvsaug.errors import ConfigError
    from nvsaug.recon import ReconConfig

    ReconConfig(ba_global_ratio=1.1).validate()            # COLMAP's own default is accepted
    for bad in (1.0, 0.5):
        with pytest.raises(ConfigError, match="ba_global_ratio"):
            ReconConfig(ba_global_ratio=bad).validate()


def test_global_ba_bounds_must_allow_one_pass():
    from nvsaug.errors import ConfigError
    from nvsaug.recon import ReconConfig

    ReconConfig(ba_global_max_iterations=1, ba_global_max_refinements=1).validate()
    for bad in (dict(ba_global_max_iterations=0), dict(ba_global_max_refinements=0)):
        with pytest.raises(ConfigError, match="ba_global_max"):
            ReconConfig(**bad).validate()


def test_mapper_choice():
    assert [resolve_mapper(ReconConfig(), n) for n in (999, 5000)] == ["incremental", "global"]   # default: auto
    assert resolve_mapper(ReconConfig(mapper="incremental"), 5000) == "incremental"
    auto = ReconConfig(mapper="auto", global_min_images=1000)
    assert [resolve_mapper(auto, n) for n in (999, 1000)] == ["incremental", "global"]
    assert resolve_mapper(ReconConfig(mapper="auto", use_priors=True), 5000) == "incremental"  # priors: incremental
    with pytest.raises(ConfigError, match="--use-priors needs the incremental mapper"):
        ReconConfig(mapper="global", use_priors=True).validate()
    with pytest.raises(ConfigError, match="--mapper must be one of"):
        ReconConfig(mapper="glomap").validate()
    with pytest.raises(ConfigError, match="--sift must be one of"):
        ReconConfig(sift="surf").validate()
    with pytest.raises(ConfigError, match="prior_ba_stages must be positive"):
        ReconConfig(prior_ba_stages=(0.0, 1.0)).validate()
    with pytest.raises(ConfigError, match="global_max_track_views must be at least 3"):
        ReconConfig(global_max_track_views=2).validate()


def test_global_options_keep_a_surveys_long_tracks():
    """GLOMAP's own limit (100 views per track) would drop the tracks of a slow survey; ours is set and passed on,
    with the iterative solver chosen by size and the retriangulation as configured."""
    from nvsaug.recon.pipeline import _global_options

    assert pycolmap.GlobalPipelineOptions().mapper.track_max_num_views_per_track < ReconConfig().global_max_track_views
    opts = _global_options(ReconConfig(global_max_track_views=250, num_threads=2), 10, refine=False)
    assert opts.mapper.track_max_num_views_per_track == 250
    assert opts.mapper.skip_retriangulation and opts.mapper.bundle_adjustment.ceres.auto_select_solver_type
    assert not opts.mapper.bundle_adjustment.refine_focal_length and opts.num_threads == 2
    assert not _global_options(ReconConfig(global_retriangulation=True), 10, refine=True).mapper.skip_retriangulation


def test_track_agreement_counts_residuals_in_the_tracks_sigmas():
    from nvsaug.recon.align import track_agreement

    rng = np.random.default_rng(0)
    target = rng.uniform(-5, 5, (4000, 3))
    sigma = np.array([0.3, 0.3, 0.05])
    good = track_agreement(target + rng.standard_normal(target.shape) * sigma, target, sigma)
    # z² = mean of three squared standard normals: median 0.79² (χ²₃ median 2.37 / 3), 90th percentile 1.44²
    assert good["median_z"] == pytest.approx(np.sqrt(2.366 / 3), rel=0.05)
    assert good["p90_z"] == pytest.approx(np.sqrt(6.251 / 3), rel=0.05)
    assert good["rms_m"] == pytest.approx(list(sigma), rel=0.05)
    bent = target.copy()
    bent[:, 2] += 0.5 * np.abs(target[:, 0]) / 5          # up to 0.5 m = 10 altimeter sigmas off
    assert track_agreement(bent, target, sigma)["p90_z"] > 4.0


def test_verdict_names_the_cause_from_the_tries():
    from nvsaug.recon.verdict import verdict

    def focal(r, g):
        return {"cause": "focal", "numbers": {"ratio": r, "reproj_gain": g}}

    same = verdict([focal(0.667, 0.09), focal(0.671, 0.10), focal(0.664, 0.09)])
    assert same["cause"] == "wrong_calibration" and same["numbers"]["fx_estimate_ratio"] == pytest.approx(0.667)
    drift = verdict([focal(1.22, 0.06), focal(1.54, 0.05), focal(1.04, 0.02)])   # each seed takes fx elsewhere
    assert drift["cause"] == "distorted_model" and drift["numbers"]["focal_ratio_spread"] > 0.4
    assert verdict([focal(1.3, 0.06)])["cause"] == "ambiguous_focal"         # one try cannot tell
    few = {"cause": "few_matches", "numbers": {"registered": 3}}
    assert verdict([few, few, focal(1.2, 0.04)])["cause"] == "few_matches"
    assert verdict([{"cause": "track", "numbers": {}}, focal(1.2, 0.04)])["cause"] == "distorted_model"


def test_a_kept_model_after_a_failed_focal_check_warns_about_the_calibration():
    from nvsaug.recon import ReconConfig
    from nvsaug.recon.pipeline import _model_warnings

    tries = [{"cause": "focal", "numbers": {"ratio": 1.31, "reproj_gain": 0.012}, "passed": False},
             {"passed": True}]
    w = _model_warnings(ReconConfig(verbose=False), np.zeros(5), tries)
    assert len(w) == 1 and "1 of 2 mapper tries failed the focal check (free fx / given: 1.31)" in w[0]
    assert _model_warnings(ReconConfig(), np.zeros(5), [{"passed": True}]) == []


def test_alignment_with_a_known_lever_arm_and_usbl_noise():
    """A lawnmower survey (two legs, heading 0 and π) with the camera 0.5 m ahead of and 0.2 m above the USBL
    transponder. The labels are built as ingest builds them (USBL fix of the transponder + compass, through
    ``T_body_camera`` with the lever arm), the USBL noisy (σ 0.15 m horizontal, altimeter 0.05 m); the SfM model
    is the true camera track under an unknown similarity. The sigma-weighted fit recovers the camera track to a
    fraction of the USBL noise; labels that ignore the lever arm leave most of the 0.5 m flip between the legs."""
    from nvsaug.geometry import DEFAULT_T_BODY_CAMERA, body_to_camera_pose, make_T, pose_to_T, yaw_pitch_roll_to_quat
    from nvsaug.recon.align import align_poses

    rng = np.random.default_rng(3)
    n = 80
    leg = np.linspace(0.0, 8.0, n // 2)
    p_body = np.vstack([np.column_stack([leg, np.zeros_like(leg), np.full_like(leg, -3.0)]),
                        np.column_stack([leg[::-1], np.full_like(leg, 1.5), np.full_like(leg, -3.0)])])
    yaw = np.r_[np.zeros(n // 2), np.full(n // 2, np.pi)] + rng.normal(0, 0.02, n)
    q_body = yaw_pitch_roll_to_quat(yaw, np.full(n, 0.3), np.zeros(n))
    T_bc = make_T(DEFAULT_T_BODY_CAMERA[:3, :3], np.array([0.5, 0.0, 0.2]))     # lever arm (FLU), m
    T_true = np.stack([body_to_camera_pose(pose_to_T(p, q), T_bc) for p, q in zip(p_body, q_body)])
    sig = np.array([0.15, 0.15, 0.05])
    p_usbl = p_body + rng.normal(size=(n, 3)) * sig
    names = [f"{i:03d}.jpg" for i in range(n)]
    S = Sim3(0.37, quat_to_matrix(quat_from_axis_angle(np.array([0.3, -0.5, 0.8]), 1.1)), np.array([2.0, -1.0, 0.5]))
    inv = S.inverse()
    c_model = inv.apply(T_true[:, :3, 3])
    q_model = T_to_pose(make_T(np.einsum("ij,njk->nik", inv.R, T_true[:, :3, :3]), c_model))[1]
    err = {}
    for key, arm in (("lever arm", T_bc), ("ignored", make_T(T_bc[:3, :3], np.zeros(3)))):
        labels = np.stack([body_to_camera_pose(pose_to_T(p, q), arm) for p, q in zip(p_usbl, q_body)])
        c_lab, q_lab = T_to_pose(labels)
        ali = align_poses(names, c_model, c_lab, q_model, q_lab, max_error=2.0, sigma_pos=tuple(sig),
                          min_inlier_fraction=0.5)
        e = np.linalg.norm(ali.sim.apply(c_model) - T_true[:, :3, 3], axis=1)
        err[key] = (float(np.median(e)), float(e.max()))
    assert err["lever arm"][0] < 0.05 and err["lever arm"][1] < 0.10, err    # USBL σ 0.15 m, averaged over 80 fixes
    # the 0.5 m arm flips with the heading: no similarity absorbs it (±0.25 m about the legs' mean)
    assert err["ignored"][0] > 0.15 and err["ignored"][0] > 5 * err["lever arm"][0], err
