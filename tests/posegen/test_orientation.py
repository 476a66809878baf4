"""Orientation policies of posegen: keep, aim, perturb and mixtures (nvsaug.posegen.orientation)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nvsaug.dataset import Poses
from nvsaug.errors import ConfigError
from nvsaug.geometry import T_to_pose, look_at, quat_to_matrix
from nvsaug.posegen.core import PosegenConfig, generate_poses
from nvsaug.posegen.orientation import assign, parse_mixture, perturbation
from nvsaug.posegen.structure import Structure
from tests.posegen.scene import CAMERA, pillar_mesh, source_poses


@pytest.fixture(scope="module")
def pillar():
    return Structure.from_trimesh(pillar_mesh())


def looking_down_poses() -> Poses:
    """Four cameras 2 m out from the pillar's faces at z = −2.2, each looking 30° down at its face."""
    names, T = [], []
    for k in range(4):
        a = np.pi / 2 * k
        out = np.array([np.cos(a), np.sin(a), 0.0])
        c = 3.5 * out + [0, 0, -2.2]
        T.append(look_at(c, c - 2.0 * out + [0, 0, -2.0 * np.tan(np.deg2rad(30))]))
        names.append(f"down_{k}.png")
    p, q = T_to_pose(np.array(T))
    return Poses(names, np.arange(4) * 10**8, p, q)


def project(T_wc: np.ndarray, X: np.ndarray) -> np.ndarray:
    Xc = T_wc[:3, :3].T @ (X - T_wc[:3, 3])
    return np.array([CAMERA.fx * Xc[0] / Xc[2] + CAMERA.cx, CAMERA.fy * Xc[1] / Xc[2] + CAMERA.cy])


def test_aim_centres_the_source_target_after_a_depth_offset(pillar):
    src = looking_down_poses()
    res = generate_poses(PosegenConfig(depth_offsets=(1.0,), orientation="aim", clearance=0.1), src, CAMERA, pillar)
    assert len(res.poses) == 4 and set(res.extra["orientation"]) == {"aim"}
    Ts, Tn = src.matrices(), res.poses.matrices()
    for k in range(4):
        # the target: the source's optical axis at its measured standoff, on the pillar face 1.5 m from the axis
        target_src = Ts[k, :3, 3] + Ts[k, :3, 2] * _source_standoff(src, k, pillar)
        assert np.abs(np.abs(target_src[:2]).max() - 1.5) < 0.05
        assert np.abs(project(Tn[k], target_src) - [CAMERA.cx, CAMERA.cy]).max() < 1.0
        assert np.abs(project(Ts[k], target_src) - [CAMERA.cx, CAMERA.cy]).max() < 1.0
        assert abs(Tn[k, 2, 0]) < 1e-9 and Tn[k, 2, 1] < 0      # roll level: camera x horizontal, y points down
        assert Tn[k, 2, 3] == pytest.approx(Ts[k, 2, 3] - 1.0)  # one metre deeper
        # 1 m deeper, looking at the same point: less steep than the source's 30°
        pitch_new = np.rad2deg(np.arcsin(-Tn[k, 2, 2]))
        assert 0.0 < pitch_new < 30.0 - 5.0
        # recorded rotation = R_srcᵀ R_new
        rv = np.deg2rad([float(res.extra[f"rot_{a}_deg"][k]) for a in "xyz"])
        R = Ts[k, :3, :3] @ Rotation.from_rotvec(rv).as_matrix()
        assert np.allclose(R, Tn[k, :3, :3], atol=1e-6)
        assert float(res.extra["rotation_deg"][k]) == pytest.approx(np.rad2deg(np.linalg.norm(rv)), abs=1e-3)


def _source_standoff(src: Poses, k: int, pillar) -> float:
    from nvsaug.posegen.core import _probe
    from nvsaug.posegen.structure import pixel_rays

    T = src.matrices()[k:k + 1]
    _, med, _ = _probe(pillar, T[:, :3, 3], T[:, :3, :3], pixel_rays(CAMERA, 8, 6), 50.0)
    return float(med[0])


def test_perturb_draws_the_requested_spread():
    sigma = 7.5
    R = perturbation(sigma, 10_000, np.random.default_rng(3))
    ang = np.rad2deg(Rotation.from_matrix(R).as_euler("XYZ"))
    assert np.abs(ang.mean(axis=0)).max() < 0.3
    assert np.allclose(ang.std(axis=0), sigma, rtol=0.03)
    assert abs(np.corrcoef(ang.T)[0, 1]) < 0.05


def test_perturb_in_generate_poses_keeps_position_and_records_rotation(pillar):
    src = source_poses()
    res = generate_poses(PosegenConfig(standoff_offsets=(0.3,), orientation="perturb", rotation_deg=4.0,
                                       mode="random", per_pose=40, seed=2), src, CAMERA, pillar)
    assert set(res.extra["orientation"]) == {"perturb"} and len(res.poses) > 200
    idx = src.index()
    Rs = quat_to_matrix(src.quats[[idx[n] for n in res.extra["source_image"]]])
    Rn = quat_to_matrix(res.poses.quats)
    rv = np.deg2rad(np.array([[float(x) for x in res.extra[f"rot_{a}_deg"]] for a in "xyz"]).T)
    assert np.allclose(np.einsum("nij,njk->nik", Rs, Rotation.from_rotvec(rv).as_matrix()), Rn, atol=1e-6)
    eul = np.rad2deg(Rotation.from_rotvec(rv).as_euler("XYZ"))
    assert 3.0 < eul.std(axis=0).mean() < 5.0  # σ = 4° per axis
    # positions follow the standoff rule of the source (along its optical axis), not the perturbed one
    shift = res.poses.positions - src.positions[[idx[n] for n in res.extra["source_image"]]]
    axis = Rs[:, :, 2]
    st = np.array([float(x) for x in res.extra["standoff_shift"]])
    assert np.allclose(shift, -st[:, None] * axis, atol=1e-9)


def test_mixture_shares_come_out_as_asked(pillar):
    src = source_poses()
    conf = PosegenConfig(standoff_offsets=(-0.2, 0.4), orientation="keep:0.3,aim:0.4,perturb:0.3", mode="random",
                         per_pose=140, seed=5, rotation_deg=3.0)
    res = generate_poses(conf, src, CAMERA, pillar)
    got = np.array(res.extra["orientation"])
    assert len(got) >= 1000
    for name, share in (("keep", 0.3), ("aim", 0.4), ("perturb", 0.3)):
        assert abs(np.mean(got == name) - share) < 0.05, name
    keep = np.flatnonzero(got == "keep")
    assert np.allclose([float(res.extra["rotation_deg"][i]) for i in keep], 0.0, atol=1e-6)


def test_mixture_parsing_and_exact_assignment():
    assert parse_mixture("aim") == {"aim": 1.0}
    assert parse_mixture("keep:1, aim:3") == {"keep": 0.25, "aim": 0.75}
    lab = assign(parse_mixture("keep:0.3,aim:0.7"), 1000, np.random.default_rng(0))
    assert np.sum(lab == "keep") == 300 and np.sum(lab == "aim") == 700
    for bad in ("level", "keep:x", "keep:-1", "keep:0", ""):
        with pytest.raises(ConfigError, match="--orientation"):
            parse_mixture(bad)
    with pytest.raises(ConfigError, match="rotation_deg"):
        PosegenConfig(depth_offsets=(1,), rotation_deg=-1)


def test_keep_is_unchanged_by_the_orientation_stream(pillar):
    """The default policy draws no random numbers from posegen's own stream: seeded subsets stay as before."""
    src = source_poses()
    a = generate_poses(PosegenConfig(standoff_offsets=(0.2, 0.5), count=5, seed=4), src, CAMERA, pillar)
    b = generate_poses(PosegenConfig(standoff_offsets=(0.2, 0.5), count=5, seed=4, orientation="aim"), src, CAMERA,
                       pillar)
    assert a.poses.images == b.poses.images
    assert np.allclose(a.poses.positions, b.poses.positions)
