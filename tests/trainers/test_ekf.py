"""The pose EKF (nvsaug.trainers.ekf) on simulated trajectories with known noise."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from nvsaug.geometry import quat_angle_deg, quat_from_rotvec, quat_multiply
from nvsaug.trainers.ekf import (
    ACCEPTED,
    MISSING,
    REJECTED,
    RESET,
    EKFConfig,
    FrameMeasurements,
    PoseEKF,
    grid_search,
    nees,
    perturb_quats,
    process_noise,
    run_filter,
    simulate_constant_velocity,
)

QA, QW = 2e-3, 1e-3          # true process noise spectral densities
SP, SR_DEG = 0.10, 3.0       # regressor position std (m) and rotation std (deg)
SC_DEG, SALT = 1.0, 0.02     # compass std (deg), altimeter std (m)
V0_STD, W0_STD = 0.2, 0.1    # prior std of v and ω at initialisation


def _sim(rng, n=80, dt=None, with_sensors=True, t_cb=np.zeros(3)):
    if dt is None:
        dt = rng.uniform(0.15, 0.25, n - 1)
    v0 = rng.normal(0, V0_STD, 3)      # initial rates drawn from the filter's prior (v0 = 0 ± V0_STD)
    w0 = rng.normal(0, W0_STD, 3)
    tr = simulate_constant_velocity(n, dt, QA, QW, rng, v0=v0, w0=w0, t0_ns=1_700_000_000_000_000_000)
    sp = np.full((n, 3), SP) * rng.uniform(0.5, 1.5, (n, 1))       # per-frame (MC-dropout-like) std
    sr = np.full((n, 3), np.radians(SR_DEG)) * rng.uniform(0.5, 1.5, (n, 1))
    kw = dict(position=tr.position + rng.standard_normal((n, 3)) * sp, position_std=sp,
              quat=perturb_quats(tr.quat, sr, rng), rotation_std=sr, t_cb=t_cb)
    if with_sensors:
        from nvsaug.geometry import quat_to_matrix
        body_z = tr.position[:, 2] + np.einsum("nij,j->ni", quat_to_matrix(tr.quat), t_cb)[:, 2]
        kw.update(compass_quat=perturb_quats(tr.quat, np.radians(SC_DEG), rng), compass_std_rad=np.radians(SC_DEG),
                  altitude=body_z + rng.standard_normal(n) * SALT, altitude_std=SALT)
    return tr, FrameMeasurements(tr.t_ns, **kw)


def _conf(**kw):
    base = dict(accel_psd=QA, ang_accel_psd=QW, init_vel_std=V0_STD, init_angvel_std=W0_STD,
                min_pos_std=0.0, min_rot_std_deg=0.0)
    base.update(kw)
    return EKFConfig(**base)


def test_nees_within_chi2_bounds():
    """M=30 runs × 60 frames, jittered dt (0.15–0.25 s) plus one 3 s gap, all four sensors, lever arm.

    With a consistent filter M·NEES̄_k ~ χ²(M·12): the 95 % two-sided bounds on the run-averaged NEES are
    [χ²_{0.025}(360)/30, χ²_{0.975}(360)/30] = [10.31, 13.82]. We require ≥ 85 % of the frames inside
    (95 % expected) and the grand mean within 12 ± 10 %.
    """
    rng = np.random.default_rng(1)
    M, n, dim = 30, 60, 12
    dt = rng.uniform(0.15, 0.25, n - 1)
    dt[30] = 3.0
    t_cb = np.array([0.0, 0.1, -0.3])
    runs = []
    for _ in range(M):
        tr, meas = _sim(rng, n, dt=dt, t_cb=t_cb)
        res = run_filter(meas, _conf(gate_prob=None))
        runs.append(nees(res, tr.position, tr.velocity, tr.quat, tr.angvel))
    avg = np.mean(runs, axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], M * dim) / M
    assert (lo, hi) == pytest.approx((10.31, 13.82), abs=0.01)
    inside = np.mean((avg > lo) & (avg < hi))
    assert inside >= 0.85, f"only {inside:.0%} of frames inside [{lo:.2f}, {hi:.2f}]; NEES̄={avg}"
    assert 0.9 * dim < avg.mean() < 1.1 * dim


def test_nees_position_block_and_overconfidence_detected():
    """The same check on the 3-dof position block, and the test fails a filter with wrong process noise."""
    rng = np.random.default_rng(2)
    M, n = 30, 50
    good, bad = [], []
    for _ in range(M):
        tr, meas = _sim(rng, n, with_sensors=False)
        args = (tr.position, tr.velocity, tr.quat, tr.angvel)
        good.append(nees(run_filter(meas, _conf(gate_prob=None)), *args, idx=slice(0, 3)))
        bad.append(nees(run_filter(meas, _conf(gate_prob=None, accel_psd=QA / 1000)), *args, idx=slice(0, 3)))
    lo, hi = chi2.ppf([0.025, 0.975], M * 3) / M          # [2.19, 3.94]
    g, b = np.mean(good, 0), np.mean(bad, 0)
    assert np.mean((g > lo) & (g < hi)) >= 0.85
    assert np.mean(b[n // 2:] > hi) > 0.5               # 1000× too little process noise: overconfident


def test_gating_rejects_injected_outliers():
    rng = np.random.default_rng(3)
    n = 200
    tr, meas = _sim(rng, n, with_sensors=False)
    clean_pos = meas.position.copy()
    pos_out = np.array([20, 55, 56, 90, 120, 150, 170, 199])
    rot_out = np.array([30, 31, 77, 130, 160, 185])
    dirs = rng.standard_normal((len(pos_out), 3))
    meas.position[pos_out] += 3.0 * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)   # 3 m ≫ 0.1 m
    axes = rng.standard_normal((len(rot_out), 3))
    meas.quat[rot_out] = quat_multiply(meas.quat[rot_out],
                                       quat_from_rotvec(np.radians(60) * axes / np.linalg.norm(axes, axis=1,
                                                                                               keepdims=True)))
    res = run_filter(meas, _conf(gate_prob=0.9999))
    assert set(np.flatnonzero(res.status["position"] == REJECTED)) == set(pos_out)
    assert set(np.flatnonzero(res.status["orientation"] == REJECTED)) == set(rot_out)
    c = res.counts()
    assert c["position"]["rejected"] == 8 and c["orientation"]["rejected"] == 6
    assert c["position"]["reset"] == 0 and c["compass"]["missing"] == n
    err = np.linalg.norm(res.position - tr.position, axis=1)
    # without the gate the outliers pull the estimate off by decimetres
    res0 = run_filter(meas, _conf(gate_prob=None))
    err0 = np.linalg.norm(res0.position - tr.position, axis=1)
    assert err[pos_out].max() < 0.3 < err0[pos_out].max()
    assert np.median(quat_angle_deg(res.quat[rot_out], tr.quat[rot_out])) < 5.0
    assert np.median(quat_angle_deg(res0.quat[rot_out], tr.quat[rot_out])) > 10.0
    # the clean measurements are identical to the first: the gated filter equals a filter that never saw them
    meas.position[pos_out] = np.nan
    assert np.allclose(run_filter(meas, _conf(gate_prob=0.9999)).position[:pos_out[0]], res.position[:pos_out[0]])
    assert np.isfinite(clean_pos).all()


def test_gate_reset_recovers_from_a_bad_start():
    rng = np.random.default_rng(4)
    tr, meas = _sim(rng, 60, with_sensors=False)
    meas.position[0] += [5.0, 0.0, 0.0]
    res = run_filter(meas, _conf(gate_prob=0.999, max_consecutive_rejects=5))
    s = res.status["position"]
    assert list(s[1:6]) == [REJECTED] * 4 + [RESET]
    assert np.all(s[6:] == ACCEPTED) or np.sum(s[6:] == REJECTED) <= 1
    assert np.linalg.norm(res.position[-1] - tr.position[-1]) < 0.3


def test_quaternion_stays_unit():
    rng = np.random.default_rng(5)
    n = 300
    tr = simulate_constant_velocity(n, 0.2, 1e-2, 0.5, rng, w0=(0.8, -1.2, 2.0))   # fast tumbling
    meas = FrameMeasurements(tr.t_ns, tr.position + 0.05 * rng.standard_normal((n, 3)), np.full((n, 3), 0.05),
                             perturb_quats(tr.quat, np.radians(10), rng), np.full((n, 3), np.radians(10)))
    res = run_filter(meas, EKFConfig(accel_psd=1e-2, ang_accel_psd=0.5, gate_prob=None))
    norms = np.linalg.norm(res.quat, axis=1)
    assert np.max(np.abs(norms - 1.0)) < 1e-12
    assert np.all(res.quat[:, 0] >= 0)
    # and it still tracks: better than the raw 10°-per-axis measurements (median ≈ 15°)
    assert np.median(quat_angle_deg(res.quat, tr.quat)) < 0.85 * np.median(quat_angle_deg(meas.quat, tr.quat))


def _textbook_kf(t_ns, z, R, z_alt, r_alt, q_acc, v0_std):
    """Hand-derived linear KF on x = (p, v) ∈ R⁶ (Bar-Shalom's white-noise-acceleration model). With an
    altimeter the height starts at its first reading and the regressor's z is not fused (x, y only)."""
    n = len(t_ns)
    x = np.concatenate([z[0], np.zeros(3)])
    P = np.zeros((6, 6))
    P[:3, :3] = R[0]
    P[3:, 3:] = v0_std**2 * np.eye(3)
    rows = [0, 1, 2]
    if z_alt is not None:
        x[2], P[2, :], P[:, 2], P[2, 2] = z_alt[0], 0.0, 0.0, r_alt
        rows = [0, 1]
    xs, Ps = [], []
    for k in range(n):
        if k > 0:
            dt = (t_ns[k] - t_ns[k - 1]) * 1e-9
            F = np.block([[np.eye(3), dt * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])
            Q = q_acc * np.block([[dt**3 / 3 * np.eye(3), dt**2 / 2 * np.eye(3)],
                                  [dt**2 / 2 * np.eye(3), dt * np.eye(3)]])
            x = F @ x
            P = F @ P @ F.T + Q
            H = np.hstack([np.eye(3), np.zeros((3, 3))])[rows]
            S = H @ P @ H.T + R[k][np.ix_(rows, rows)]
            K = P @ H.T @ np.linalg.inv(S)
            x = x + K @ (z[k][rows] - H @ x)
            P = (np.eye(6) - K @ H) @ P
        if z_alt is not None and k > 0:
            H = np.zeros((1, 6))
            H[0, 2] = 1.0
            S = H @ P @ H.T + r_alt
            K = P @ H.T / S
            x = x + (K * (z_alt[k] - x[2])).ravel()
            P = (np.eye(6) - K @ H) @ P
        xs.append(x.copy())
        Ps.append(P.copy())
    return np.array(xs), np.array(Ps)


@pytest.mark.parametrize("with_altimeter", [False, True])
def test_linear_special_case_matches_textbook_kf(with_altimeter):
    rng = np.random.default_rng(6)
    n = 120
    dt = rng.uniform(0.1, 0.4, n - 1)
    dt[60] = 5.0
    tr = simulate_constant_velocity(n, dt, QA, QW, rng)
    sp = rng.uniform(0.05, 0.3, (n, 3))
    z = tr.position + sp * rng.standard_normal((n, 3))
    z_alt = tr.position[:, 2] + 0.03 * rng.standard_normal(n) if with_altimeter else None
    meas = FrameMeasurements(tr.t_ns, z, sp, altitude=z_alt, altitude_std=0.03 if with_altimeter else None)
    conf = _conf(gate_prob=None)
    res = run_filter(meas, conf)
    xs, Ps = _textbook_kf(tr.t_ns, z, np.array([np.diag(s**2) for s in sp]), z_alt, 0.03**2, QA, V0_STD)
    assert np.max(np.abs(res.position - xs[:, :3])) < 1e-9
    assert np.max(np.abs(res.velocity - xs[:, 3:])) < 1e-9
    assert np.max(np.abs(res.P[:, :6, :6] - Ps)) < 1e-9
    # a gate that rejects nothing changes nothing
    res_g = run_filter(meas, _conf(gate_prob=0.99999))
    assert np.all(res_g.status["position"] == ACCEPTED)
    assert np.max(np.abs(res_g.position - xs[:, :3])) < 1e-9


def test_process_noise_block():
    Q = process_noise(0.5, 2.0, 3.0)
    assert Q[0, 0] == pytest.approx(2.0 * 0.5**3 / 3) and Q[0, 3] == pytest.approx(2.0 * 0.5**2 / 2)
    assert Q[3, 3] == pytest.approx(2.0 * 0.5) and Q[9, 9] == pytest.approx(3.0 * 0.5)
    assert Q[0, 1] == 0 and Q[0, 6] == 0
    assert np.allclose(Q, Q.T) and np.all(np.linalg.eigvalsh(Q) > 0)


def test_altimeter_lever_arm_jacobian():
    """H_θ of the altimeter model ``h = p_z + (R t_cb)_z`` against a finite difference of Exp(δθ)."""
    ekf = PoseEKF(EKFConfig(), t_cb=np.array([0.2, -0.4, 0.7]))
    ekf.initialize(np.array([1.0, 2.0, -3.0]), np.eye(3), q=quat_from_rotvec(np.array([0.3, -0.5, 1.1])),
                   R_q=np.eye(3))
    from nvsaug.geometry import quat_to_matrix, skew
    h = lambda q: (quat_to_matrix(q) @ ekf.t_cb)[2]  # noqa: E731
    num = np.array([(h(quat_multiply(ekf.q, quat_from_rotvec(e * 1e-6))) - h(quat_multiply(ekf.q, quat_from_rotvec(-e * 1e-6)))) / 2e-6
                    for e in np.eye(3)])
    ana = -(quat_to_matrix(ekf.q) @ skew(ekf.t_cb))[2]
    assert np.allclose(num, ana, atol=1e-8)


def test_gaps_and_missing_sensors():
    rng = np.random.default_rng(7)
    n = 100
    dt = np.full(n - 1, 0.2)
    dt[49] = 20.0                               # 20 s of dropped frames
    tr, meas = _sim(rng, n, dt=dt)
    # sensors drop out for a stretch, the compass entirely late in the run
    meas.compass_quat[60:] = np.nan
    meas.altitude[10:30] = np.nan
    meas.position[:3] = np.nan                  # regressor missing at the start: initialise at frame 3
    res = run_filter(meas, _conf())
    assert np.all(np.isnan(res.position[:3])) and np.all(np.isfinite(res.position[3:]))
    assert np.all(res.status["compass"][60:] == MISSING) and np.all(res.status["compass"][3:60] == ACCEPTED)
    assert np.all(res.status["altimeter"][10:30] == MISSING)
    # the gap inflates the covariance, and the first reading after it is accepted
    sd_before = np.sqrt(np.trace(res.P[49][:3, :3]))
    ekf = PoseEKF(_conf())
    ekf.P = res.P[49].copy()
    ekf.predict(20.0)
    assert np.sqrt(np.trace(ekf.P[:3, :3])) > 3 * sd_before
    assert res.status["position"][50] == ACCEPTED
    assert np.linalg.norm(res.position[-1] - tr.position[-1]) < 0.3
    # regressor only (no compass, no altimeter) and compass-only orientation
    only_reg = FrameMeasurements(meas.t_ns, meas.position, meas.position_std, meas.quat, meas.rotation_std)
    r1 = run_filter(only_reg, _conf())
    assert all(np.all(r1.status[c] == MISSING) for c in ("compass", "altimeter"))
    assert np.median(quat_angle_deg(r1.quat[3:], tr.quat[3:])) < SR_DEG
    compass_only = FrameMeasurements(meas.t_ns, meas.position, meas.position_std,
                                     compass_quat=perturb_quats(tr.quat, np.radians(SC_DEG), rng),
                                     compass_std_rad=np.radians(SC_DEG))
    r2 = run_filter(compass_only, _conf())
    assert np.all(r2.status["orientation"] == MISSING)
    raw = np.median(quat_angle_deg(compass_only.compass_quat[3:], tr.quat[3:]))   # ≈ 1.5° for 1° per axis
    assert np.median(quat_angle_deg(r2.quat[3:], tr.quat[3:])) < 0.85 * raw
    # no regressor at all: nothing to initialise from, every output NaN, nothing crashes
    none = FrameMeasurements(meas.t_ns, np.full((n, 3), np.nan))
    assert np.all(np.isnan(run_filter(none).position))
    with pytest.raises(ValueError, match="non-decreasing"):
        FrameMeasurements(meas.t_ns[::-1], meas.position)


def test_grid_search_picks_the_true_process_noise_order():
    rng = np.random.default_rng(8)
    tr, meas = _sim(rng, 150, with_sensors=False)

    def score(res):
        return float(np.mean(np.linalg.norm(res.position - tr.position, axis=1)))

    best, table = grid_search(meas, _conf(), {"accel_psd": [2e-6, 2e-3, 2.0]}, score)
    assert len(table) == 3 and best.accel_psd == pytest.approx(2e-3)
    assert table[1]["score"] == min(t["score"] for t in table)
    with pytest.raises(ValueError, match="no field"):
        grid_search(meas, _conf(), {"nope": [1.0]}, score)


def test_confident_but_wrong_regressor_does_not_gate_out_the_sensors():
    """Out of distribution the regressor can be far off while its MC-dropout spread stays small (seen on
    the depth benchmark: 26° and 2.7 m off with a 3° / 0.2 m spread). The compass and altimeter must still
    hold orientation and height; the regressor is what the gate rejects."""
    rng = np.random.default_rng(9)
    n = 60
    tr, meas = _sim(rng, n)
    meas.quat = quat_multiply(meas.quat, quat_from_rotvec(np.radians([0.0, 25.0, 0.0])))   # biased 25°
    meas.position = meas.position + [0.3, -0.2, -2.5]                                     # 2.5 m too deep
    k = 10
    res = run_filter(meas, EKFConfig(max_consecutive_rejects=k))   # the fuse defaults (initial ω std 0.5 rad/s)
    c = res.counts()
    assert c["compass"]["rejected"] == 0 and c["orientation"]["used"] == 0 and c["orientation"]["reset"] == 0
    # the height starts at the altimeter's and the regressor's z is not fused, so the altimeter is never gated
    assert np.all(res.status["altimeter"] == ACCEPTED)
    ang = quat_angle_deg(res.quat, tr.quat)
    assert np.median(ang) < 1.5 * SC_DEG < 25.0
    assert np.max(np.abs(res.position[:, 2] - tr.position[:, 2])) < 0.1
    # fusing the regressor's z as well: its 2.5 m error gates out the whole position, x and y included, while
    # the altimeter (its resets included) still holds the height
    res_z = run_filter(meas, EKFConfig(max_consecutive_rejects=k, regressor_z_with_altimeter=True))
    assert np.sum(res_z.status["position"][1:] == ACCEPTED) == 0
    assert np.max(np.abs(res_z.position[:, 2] - tr.position[:, 2])) < 0.1
