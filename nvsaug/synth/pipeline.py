"""``main(conf, out)``: one synthetic mapping run, written as a ROV would log it, plus ground truth.

Per camera frame at time t: body pose ``T_wb(t)`` from the lawnmower trajectory, camera pose
``T_wc = T_wb · T_body_camera``; render J and range z; ``I = g_t · (J·e^{-β_D z} + B∞(1 − e^{-β_B z})) + n``
with ``g_t`` a slow brightness drift and ``n ~ N(0, σ²(0.5 + I))`` sensor noise (plus lamp-lit
particles in turbid water); JPEG. Sensors run on
their own clocks from 1 s before the first frame to 1 s after the last. Everything random comes from
``numpy.random.SeedSequence(seed)``; the structure itself is the same for every seed.

Output (docs/run_formats.md): the log (``run.bag`` | ``bag/`` | csv folder), ``gt_camera_poses.csv``,
``scene.ply`` (structure + floor, world frame, vertex colours) and ``run.json``, written into a temporary
sibling folder that is renamed to ``out`` only when complete.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nvsaug.errors import NvsaugError
from nvsaug import __version__
from nvsaug.dataset import Poses, write_poses_csv
from nvsaug.files import atomic_write_json
from nvsaug.geometry import DEFAULT_T_BODY_CAMERA, T_to_pose, body_to_camera_pose, pose_to_T
from nvsaug.synth.config import LOG_NAMES, TOPICS, SynthConfig
from nvsaug.synth.sensors import simulate
from nvsaug.synth.water import get_water

SENSOR_PAD_S = 1.0
RUN_SCHEMA = "nvsaug.synth.run/1"


class SynthError(NvsaugError):
    """A synth output folder that cannot be written (exists with other content, ...)."""


def _config_json(conf: SynthConfig) -> dict:
    return json.loads(json.dumps(conf.to_json()))


def _stage_config(conf: SynthConfig) -> dict:
    """The config the stage fingerprints: a setting left at ``None`` (its "as before" value, e.g. ``lamp``) is
    left out, so a setting added later does not invalidate the runs made before it."""
    return {k: v for k, v in _config_json(conf).items() if v is not None}


def is_complete(out: Path, conf: SynthConfig) -> bool:
    """True if ``out`` is a finished synth run of exactly this configuration (:mod:`nvsaug.stage`)."""
    from nvsaug import stage

    return stage.is_finished(out, stage.fingerprint(_stage_config(conf), {}))


def camera_times_ns(conf: SynthConfig) -> np.ndarray:
    """Camera stamps: ``t0 + k / fps`` for k = 0 … round(seconds·fps) − 1."""
    n = int(round(conf.seconds * conf.fps))
    return np.int64(conf.t0_ns) + np.arange(n, dtype=np.int64) * np.int64(round(1e9 / conf.fps))


def brightness_drift(t_s: np.ndarray, amplitude: float, rng: np.random.Generator) -> np.ndarray:
    """Slow exposure / lamp drift: ``1 + A·(0.6 sin(2πt/9 + φ1) + 0.4 sin(2πt/3.1 + φ2)) + AR(1)``."""
    ph = rng.uniform(0, 2 * np.pi, 2)
    g = 1.0 + amplitude * (0.6 * np.sin(2 * np.pi * t_s / 9.0 + ph[0]) + 0.4 * np.sin(2 * np.pi * t_s / 3.1 + ph[1]))
    e = rng.normal(0, 0.01, len(t_s))
    ar = np.zeros(len(t_s))
    for k in range(1, len(t_s)):
        ar[k] = 0.8 * ar[k - 1] + e[k]
    return g + ar


def form_image(J: np.ndarray, z: np.ndarray, water, gain: float, noise_sigma: float,
               rng: np.random.Generator | None) -> np.ndarray:
    """Water model, drift, marine snow (turbid water) and noise → uint8 RGB (rng None: noise-free)."""
    from nvsaug.synth.water import apply_water, marine_snow

    I = apply_water(J, z, water) * np.float32(gain)
    if rng is not None and water.snow > 0:
        I = I + marine_snow(I.shape[0], I.shape[1], water, rng)
    if rng is not None and noise_sigma > 0:
        I = I + rng.standard_normal(I.shape, dtype=np.float32) * (np.float32(noise_sigma) * np.sqrt(0.5 + np.clip(I, 0, 1)))
    return np.clip(np.round(I * 255.0), 0, 255).astype(np.uint8)


def encode_jpeg(rgb: np.ndarray, quality: int) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise SynthError("JPEG encoding failed")
    return buf.tobytes()



def _cameras(conf: SynthConfig, tmp: Path):
    """``(camera, render_cam, distort, log_camera)``: the true camera, the one rendered with, the lens distorter (or
    None) and the one written to the log; with a lens, its mismatched calibration file is written into ``tmp``."""
    from nvsaug.synth.render import default_camera

    camera = default_camera(conf.width, conf.height, conf.hfov_deg)
    render_cam, distort, log_camera = camera, None, camera
    if conf.lens != "none":  # true lens in the frames, a calibration that does not match in the log
        from dataclasses import replace

        from nvsaug.synth.lens import LENSES, Distorter, mismatched_calibration

        model, dist = LENSES[conf.lens]
        camera = replace(camera, distortion=list(dist), model=model)
        distort = Distorter(camera)
        render_cam = distort.canvas
        log_camera = replace(camera, fx=camera.fx * 10, fy=camera.fy * 10, distortion=[0.0] * 4, model="PINHOLE")
        mismatched_calibration(tmp / "camera_calibration.yaml", camera)
    return camera, render_cam, distort, log_camera


@dataclass
class _Motion:
    """The run's trajectory sampled at the frames, its sensor readings and the per-frame image parameters."""
    T_bc: np.ndarray
    sens: dict
    t_cam: np.ndarray
    T_wc: np.ndarray
    cam_pos: np.ndarray
    cam_q: np.ndarray
    gains: np.ndarray
    cam_recv: np.ndarray
    rng_img: np.random.Generator


def _simulate_motion(conf: SynthConfig, scene) -> _Motion:
    """Trajectory, sensors, camera poses, brightness drift and frame receive stamps (from ``SeedSequence(seed)``)."""
    from nvsaug.synth.trajectory import Trajectory

    T_bc = DEFAULT_T_BODY_CAMERA.copy()
    T_bc[:3, 3] = np.asarray(conf.lever_arm, dtype=np.float64)
    rng_traj, rng_sens, rng_img, rng_drift = (np.random.default_rng(s)
                                              for s in np.random.SeedSequence(conf.seed).spawn(4))
    traj = Trajectory(scene, conf.mean_depth(), rng_traj, t_start=-SENSOR_PAD_S, pitch_deg=conf.pitch_deg)
    sc = conf.sensors
    t_cam = camera_times_ns(conf)
    t_cam_s = (t_cam - np.int64(conf.t0_ns)).astype(np.float64) * 1e-9
    end_s = float(t_cam_s[-1]) + SENSOR_PAD_S
    sens = simulate(traj, conf.t0_ns, -SENSOR_PAD_S, end_s, scene.seabed_z, sc, rng_sens)
    p_b, q_b = traj.pose(t_cam_s)
    T_wc = body_to_camera_pose(pose_to_T(p_b, q_b), T_bc)
    cam_pos, cam_q = T_to_pose(T_wc)
    gains = brightness_drift(t_cam_s, conf.drift, rng_drift)
    cam_recv = t_cam + np.round(rng_sens.uniform(*sc.latency_ms, len(t_cam)) * 1e6).astype(np.int64)
    return _Motion(T_bc, sens, t_cam, T_wc, cam_pos, cam_q, gains, cam_recv, rng_img)


def _write_log(conf: SynthConfig, tmp: Path, scene, water, render_cam, distort, log_camera, mo: _Motion,
               progress: bool) -> list[float]:
    """Render every frame and write it to the log in ``tmp``, merged with the sensor messages in receive order;
    returns the visible (finite range) fraction of each frame."""
    from tqdm import tqdm

    from nvsaug.synth.render import Renderer
    from nvsaug.synth.writers import open_writer

    sc, sens, t_cam, cam_recv, gains = conf.sensors, mo.sens, mo.t_cam, mo.cam_recv, mo.gains
    # sensor messages in receive order, merged with the frames as they are rendered
    events = []
    for kind, s in sens.items():
        for i in range(len(s.t_ns)):
            events.append((int(s.recv_ns[i]), kind, int(s.t_ns[i]), s.values[i]))
    events.sort(key=lambda e: (e[0], e[1]))
    sigmas = {"compass_yaw_deg": sc.compass_yaw_sigma_deg, "compass_tilt_deg": sc.compass_tilt_sigma_deg}
    writer = open_writer(tmp, conf.format, log_camera, sigmas, T_body_camera=mo.T_bc)
    ei = 0

    def flush_until(recv: int | None):
        nonlocal ei
        while ei < len(events) and (recv is None or events[ei][0] <= recv):
            r, kind, t, v = events[ei]
            if kind == "usbl":
                writer.usbl(t, r, v)
            elif kind == "altimeter":
                writer.altimeter(t, r, float(v[0]))
            else:
                writer.compass(t, r, v)
            ei += 1

    visible = []
    trans, ovl, rng_ovl = _frame_effects(conf, len(t_cam))
    try:
        with Renderer(scene, render_cam, water_Kd=water.Kd, lamp_intensity=conf.lamp) as rend:
            for k in tqdm(range(len(t_cam)), desc=f"synth {conf.scene}", unit="frame", disable=not progress,
                          leave=False):
                J, z = rend.render(mo.T_wc[k])
                if distort is not None:
                    J, z = distort(J, z)
                visible.append(float(np.isfinite(z).mean()))
                rgb = form_image(J, z, water, gains[k], conf.noise_sigma, mo.rng_img)
                if trans is not None:
                    rgb = np.round(trans.apply(rgb.astype(np.float32) / 255.0, k) * 255.0).astype(np.uint8)
                if ovl is not None:
                    rgb = ovl.burn_clock(ovl.occlude(rgb, gains[k], conf.noise_sigma, rng_ovl), int(t_cam[k]))
                flush_until(int(cam_recv[k]))
                writer.frame(int(t_cam[k]), int(cam_recv[k]), encode_jpeg(rgb, conf.jpeg_quality))
        flush_until(None)
    finally:
        writer.close()
    return visible


def _frame_effects(conf: SynthConfig, n_frames: int):
    """``(transients, overlay, overlay_rng)``, each None when not configured (seeded from ``conf.seed``)."""
    trans = None
    if conf.transients:
        from nvsaug.synth.transients import TransientConfig, Transients

        trans = Transients(conf.width, conf.height, n_frames, np.random.default_rng([conf.seed, 7]),
                           TransientConfig(fps=conf.fps))
    ovl, rng_ovl = None, None
    if conf.overlay:
        from nvsaug.synth.overlay import Overlay

        ovl, rng_ovl = Overlay(conf.width, conf.height), np.random.default_rng([conf.seed, 11])
    return trans, ovl, rng_ovl


def _run_json(conf: SynthConfig, scene, water, camera, log_camera, mo: _Motion, visible: list[float],
              t_wall: float) -> dict:
    """The contents of ``run.json`` (``elapsed_s``: wall time since ``t_wall``, taken last)."""
    sc, t_cam = conf.sensors, mo.t_cam
    u = mo.sens["usbl"]
    return {
        "schema": RUN_SCHEMA,
        "tool_version": __version__,
        "config": _config_json(conf),
        "scene": conf.scene,
        "seconds": conf.seconds,
        "turbidity": conf.turbidity,
        "depth": conf.mean_depth(),
        "seed": conf.seed,
        "seabed_z": scene.seabed_z,
        "world_frame": "ENU",
        "format": conf.format,
        "log": LOG_NAMES[conf.format],
        "topics": {k: {"topic": TOPICS[k], "type": t} for k, t in _msgtypes().items()},
        "rates_hz": {"camera": conf.fps, "usbl": sc.usbl_hz, "altimeter": sc.altimeter_hz,
                     "compass": sc.compass_hz},
        "noise": {"usbl_sigma_m": sc.usbl_sigma_m, "usbl_sigma_z_m": sc.usbl_sigma_z_m,
                  "usbl_outlier_fraction": sc.usbl_outlier_fraction, "usbl_outlier_m": list(sc.usbl_outlier_m),
                  "altimeter_sigma_m": sc.altimeter_sigma_m, "compass_yaw_sigma_deg": sc.compass_yaw_sigma_deg,
                  "compass_tilt_sigma_deg": sc.compass_tilt_sigma_deg, "image_noise_sigma": conf.noise_sigma,
                  "brightness_drift": conf.drift},
        "usbl_outlier_stamps_ns": [int(t) for t in u.t_ns[u.outlier]],
        "T_body_camera": np.asarray(mo.T_bc).tolist(),
        "camera": {"width": camera.width, "height": camera.height, "fx": camera.fx, "fy": camera.fy,
                   "cx": camera.cx, "cy": camera.cy, "distortion": list(camera.distortion), "model": camera.model},
        "structure_bounds": {"min": scene.bounds_min.tolist(), "max": scene.bounds_max.tolist()},
        "structure_centre": scene.centre.tolist(),
        "standoff_m": scene.standoff,
        "water": water.to_json(),
        "frames": len(t_cam),
        "t_first_ns": int(t_cam[0]),
        "t_last_ns": int(t_cam[-1]),
        "mean_visible_fraction": float(np.mean(visible)),
        "gt": "gt_camera_poses.csv",
        "mesh": "scene.ply",
        **({"lens": conf.lens, "calibration_file": "camera_calibration.yaml",
            "logged_camera": {"fx": log_camera.fx, "fy": log_camera.fy, "distortion": log_camera.distortion}}
           if conf.lens != "none" else {}),
        **({"overlay": {"clock": "top-left box, YYYY-MM-DD HH:MM:SS.cc", "occluder": "vehicle part bottom-right, "
                        "tether stub from the top edge", "regions": "nvsaug.synth.overlay.overlay_regions"}}
           if conf.overlay else {}),
        "elapsed_s": round(time.perf_counter() - t_wall, 2),
    }


def _write_run(conf: SynthConfig, dst: Path, progress: bool) -> None:
    """Simulate and write the whole run into the build folder ``dst``."""
    from nvsaug.synth.scene import build_scene, scene_trimesh

    dst.mkdir(parents=True)
    t_wall = time.perf_counter()
    scene = build_scene(conf.scene)
    water = get_water(conf.turbidity)
    camera, render_cam, distort, log_camera = _cameras(conf, dst)
    mo = _simulate_motion(conf, scene)
    visible = _write_log(conf, dst, scene, water, render_cam, distort, log_camera, mo, progress)
    names = [f"{int(t)}.jpg" for t in mo.t_cam]
    write_poses_csv(dst / "gt_camera_poses.csv", Poses(names, mo.t_cam, mo.cam_pos, mo.cam_q))
    scene_trimesh(scene).export(dst / "scene.ply")
    atomic_write_json(dst / "run.json", _run_json(conf, scene, water, camera, log_camera, mo, visible, t_wall))


def main(conf: SynthConfig, out: Path | str, progress: bool = True, overwrite: bool = False) -> Path:
    """The synth stage (:mod:`nvsaug.stage`): one synthetic mapping run into ``out``; → ``out``. A finished run of
    the same config returns at once; an ``out`` made with another is replaced only with ``overwrite``."""
    from nvsaug import stage

    return stage.run("synth", out, _stage_config(conf), {}, lambda dst: _write_run(conf, dst, progress),
                     overwrite=overwrite)


def _msgtypes() -> dict[str, str]:
    from nvsaug.synth.writers import MSGTYPES

    return MSGTYPES


def render_true_views(scene_name: str, T_wc: np.ndarray, width: int, height: int, turbidity: str = "clear",
                      hfov_deg: float = 70.0, lamp: float | None = None,
                      camera: SynthConfig | None = None) -> np.ndarray:
    """Underwater renders (N, H, W, 3) uint8 of a built-in scene from camera-to-world poses (OpenCV axes), with the
    camera of :func:`nvsaug.synth.render.default_camera` — ground truth for QA. ``lamp``: the lamp's intensity as in
    :class:`~nvsaug.synth.config.SynthConfig`.

    ``camera`` None: noise-free. Else the frames a run with that config would record at these poses: its brightness
    drift (over the views in order, at ``camera.fps``), marine snow, sensor noise and JPEG quality, seeded by
    ``camera.seed``."""
    import cv2

    from nvsaug.synth.render import Renderer, default_camera
    from nvsaug.synth.scene import build_scene

    scene = build_scene(scene_name)
    water = get_water(turbidity)
    T_all = np.asarray(T_wc, dtype=np.float64).reshape(-1, 4, 4)
    rng = np.random.default_rng([camera.seed, 23]) if camera is not None else None
    gains = (brightness_drift(np.arange(len(T_all)) / camera.fps, camera.drift, rng) if camera is not None
             else np.ones(len(T_all)))
    imgs = []
    with Renderer(scene, default_camera(width, height, hfov_deg), water_Kd=water.Kd, lamp_intensity=lamp) as r:
        for T, g in zip(T_all, gains):
            J, z = r.render(T)
            if camera is None:
                imgs.append(form_image(J, z, water, 1.0, 0.0, None))
                continue
            rgb = form_image(J, z, water, float(g), camera.noise_sigma, rng)
            buf = np.frombuffer(encode_jpeg(rgb, camera.jpeg_quality), np.uint8)
            imgs.append(cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB))
    return np.stack(imgs)
