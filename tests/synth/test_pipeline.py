"""Library entry behaviour: determinism, formats (ros2, mcap, csv), skip / refuse / atomic output, pillar."""

from __future__ import annotations

import csv
import hashlib
import json

import numpy as np
import pytest

from nvsaug.dataset import read_poses_csv
from nvsaug.geometry import quat_to_matrix
from nvsaug.synth import SynthConfig, main

SMALL = dict(seconds=1.0, width=96, height=72)


def _digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_same_seed_same_run_other_seed_other_noise(tmp_path):
    a = main(SynthConfig(seed=3, **SMALL), tmp_path / "a", progress=False)
    b = main(SynthConfig(seed=3, **SMALL), tmp_path / "b", progress=False)
    c = main(SynthConfig(seed=4, **SMALL), tmp_path / "c", progress=False)
    for name in ("run.bag", "gt_camera_poses.csv"):
        assert _digest(a / name) == _digest(b / name), name
    assert _digest(a / "run.bag") != _digest(c / "run.bag")
    pa = read_poses_csv(a / "gt_camera_poses.csv")
    pc = read_poses_csv(c / "gt_camera_poses.csv")
    assert list(pa.t_ns) == list(pc.t_ns)  # same clock, different wobble
    assert not np.allclose(pa.positions, pc.positions)


def test_csv_format_layout(synth_basin_csv):
    root = synth_basin_csv
    run = json.loads((root / "run.json").read_text())
    assert run["format"] == "csv" and run["log"] == "."
    frames = sorted((root / "frames").iterdir())
    assert len(frames) == run["frames"] == 30
    gt = read_poses_csv(root / "gt_camera_poses.csv")
    assert [f.name for f in frames] == sorted(gt.images) and all(f.stem.isdigit() for f in frames)
    cam = json.loads((root / "camera.json").read_text())
    assert set(cam) == {"width", "height", "fx", "fy", "cx", "cy", "distortion"} and len(cam["distortion"]) == 4
    heads = {"usbl.csv": ["t_ns", "x", "y", "z"], "altimeter.csv": ["t_ns", "range"],
             "compass.csv": ["t_ns", "qw", "qx", "qy", "qz"]}
    for name, head in heads.items():
        rows = list(csv.reader(open(root / name)))
        assert rows[0] == head, name
        t = np.array([int(r[0]) for r in rows[1:]])  # integers, not floats
        assert np.all(np.diff(t) > 0), name
        vals = np.array([[float(v) for v in r[1:]] for r in rows[1:]])
        if name == "compass.csv":
            np.testing.assert_allclose(np.linalg.norm(vals, axis=1), 1.0, atol=1e-9)
        if name == "altimeter.csv":
            assert np.all((vals > 0.5) & (vals < 4.0))
    import cv2

    assert cv2.imread(str(frames[0])).shape == (240, 320, 3)


@pytest.mark.parametrize("fmt", ["ros2", "mcap"])
def test_ros2_bags_readable(tmp_path, fmt):
    from rosbags.highlevel import AnyReader

    root = main(SynthConfig(format=fmt, **SMALL), tmp_path / fmt, progress=False)
    bag = root / "bag"
    assert (bag / "metadata.yaml").is_file()
    assert any(p.suffix == (".mcap" if fmt == "mcap" else ".db3") for p in bag.iterdir())
    counts: dict[str, int] = {}
    with AnyReader([bag]) as r:
        for con, _, raw in r.messages():
            m = r.deserialize(raw, con.msgtype)
            counts[con.topic] = counts.get(con.topic, 0) + 1
            if con.topic == "/camera/camera_info":
                assert m.k[0] == pytest.approx(json.loads((root / "run.json").read_text())["camera"]["fx"])
    assert counts["/camera/image/compressed"] == 10 and counts["/camera/camera_info"] == 10
    assert counts["/usbl/position"] == 6 and counts["/altimeter"] >= 28 and counts["/compass/imu"] >= 58


def test_skip_refuse_and_no_partial_output(tmp_path, monkeypatch):
    from nvsaug.synth.pipeline import _stage_config as pl_stage_config

    conf = SynthConfig(**SMALL)
    out = main(conf, tmp_path / "run", progress=False)
    mtime = (out / "run.json").stat().st_mtime_ns
    assert main(conf, out, progress=False) == out  # complete: skipped
    assert (out / "run.json").stat().st_mtime_ns == mtime
    from nvsaug.stage import StageError

    with pytest.raises(StageError, match="an earlier synth run with other inputs or options.*--overwrite"):
        main(SynthConfig(seed=9, **SMALL), out, progress=False)
    assert (out / "run.json").stat().st_mtime_ns == mtime
    # a setting left at None (its "as before" value) is not part of the fingerprint; once set, it is another run
    assert "lamp" not in pl_stage_config(conf) and pl_stage_config(SynthConfig(lamp=0.0, **SMALL))["lamp"] == 0.0
    with pytest.raises(StageError, match="--overwrite"):
        main(SynthConfig(lamp=0.0, **SMALL), out, progress=False)
    main(SynthConfig(seed=9, **SMALL), out, progress=False, overwrite=True)
    assert json.loads((out / "run.json").read_text())["config"]["seed"] == 9
    other = tmp_path / "other"
    other.mkdir()
    (other / "x.txt").write_text("x")
    with pytest.raises(StageError, match="not a finished nvsaug stage output"):
        main(conf, other, progress=False)
    # a run that dies half-way leaves neither the output nor its temporary folder
    import nvsaug.synth.pipeline as pl

    calls = {"n": 0}
    real = pl.encode_jpeg

    def dying(rgb, q):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return real(rgb, q)

    monkeypatch.setattr(pl, "encode_jpeg", dying)
    with pytest.raises(KeyboardInterrupt):
        main(conf, tmp_path / "killed", progress=False)
    assert not (tmp_path / "killed").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_bad_config_is_a_clear_error():
    with pytest.raises(ValueError, match="scene must be one of"):
        SynthConfig(scene="reef")
    with pytest.raises(ValueError, match="turbidity"):
        SynthConfig(turbidity="murky")
    with pytest.raises(ValueError, match="negative below the surface"):
        SynthConfig(depth=2.0)


def test_pillar_run_sees_the_pillar(synth_pillar_run):
    root = synth_pillar_run
    run = json.loads((root / "run.json").read_text())
    assert run["scene"] == "pillar" and run["turbidity"] == "sea" and run["seabed_z"] == -6.0
    lo, hi = np.array(run["structure_bounds"]["min"]), np.array(run["structure_bounds"]["max"])
    assert hi[2] - lo[2] == pytest.approx(5.0) and 0.5 <= hi[0] - lo[0] < 0.6
    gt = read_poses_csv(root / "gt_camera_poses.csv")
    c = run["camera"]
    for k in range(len(gt)):
        axis_pt = np.array([0.0, 0.0, np.clip(gt.positions[k, 2], lo[2], hi[2])])  # pillar axis at camera height
        pc = quat_to_matrix(gt.quats[k]).T @ (axis_pt - gt.positions[k])
        assert 0.9 < pc[2] < 1.7  # ≈ 1 m standoff from the surface
        u = c["fx"] * pc[0] / pc[2] + c["cx"]
        assert 0.25 * c["width"] < u < 0.75 * c["width"]


def test_cli_writes_then_skips(tmp_path):
    from typer.testing import CliRunner

    from nvsaug.cli import app

    args = ["synth", "basin", "--out", str(tmp_path / "r"), "--seconds", "0.5", "--width", "64", "--height", "48",
            "--format", "csv", "--depth", "-1.5", "--turbidity", "sea", "--seed", "2"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    assert "5 frames" in res.output and "written" in res.output
    run = json.loads((tmp_path / "r" / "run.json").read_text())
    assert (run["depth"], run["turbidity"], run["seed"], run["camera"]["width"]) == (-1.5, "sea", 2, 64)
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0 and "skipped" in res.output
    res = CliRunner().invoke(app, ["synth", "reef", "--out", str(tmp_path / "x")])
    assert res.exit_code != 0 and "scene must be one of" in res.output
