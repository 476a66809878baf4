import json

import numpy as np
import pytest
import trimesh

from nvsaug.dataset import DatasetError, Poses, read_poses_csv
from nvsaug.geometry import T_to_pose, look_at
from nvsaug.posegen.core import REASONS, PosegenConfig, generate_poses, main
from nvsaug.posegen.structure import PointStructure, Structure
from tests.posegen.scene import CAMERA, pillar_mesh, source_poses, write_scene


@pytest.fixture(scope="module")
def mesh_structure():
    return Structure.from_trimesh(pillar_mesh())


@pytest.fixture(scope="module")
def point_structure():
    pts = trimesh.sample.sample_surface(pillar_mesh(), 20000, seed=0)[0]
    return PointStructure(pts)


def counts(**kw):
    c = {r: 0 for r in REASONS}
    c.update(kw)
    return c


# One variation each, 9 source poses (8 facing the block at 2 m, 1 looking away from everything).
CASES = [
    (dict(depth_offsets=(-4,)), counts(above_water=9)),            # z = -3.5 + 4 = 0.5 > 0
    (dict(depth_offsets=(2,)), counts(too_low=9)),                 # z = -5.5 < seabed -5.02
    (dict(depth_offsets=(1.2,)), counts(too_low=9)),               # z = -4.7: 0.32 m above the seabed < 0.5 m
    (dict(standoff_offsets=(10,)), counts(outside_volume=9)),      # 10 m back: beyond the mapped box
    (dict(standoff_offsets=(-1.9,)), counts(too_close=8, outside_volume=1)),  # 0.1 m from / inside the block
    (dict(standoff_offsets=(-2.4,)), counts(too_close=8, outside_volume=1)),  # through the face, inside
    (dict(standoff_offsets=(0.5,)), counts(unmapped_view=1)),      # the outward camera sees nothing
    (dict(standoff_scales=(1.25,)), counts(standoff_unknown=1)),   # its standoff cannot be measured
]


@pytest.mark.parametrize("kw,expected", CASES)
@pytest.mark.parametrize("backend", ["mesh", "points"])
def test_rejections_per_reason(kw, expected, backend, mesh_structure, point_structure):
    st = mesh_structure if backend == "mesh" else point_structure
    if backend == "mesh":
        st.oriented = False  # the line-of-sight test alone must catch "inside" (as for points)
    res = generate_poses(PosegenConfig(**kw), source_poses(), CAMERA, st)
    got = {r: res.counts[r] for r in REASONS}
    assert got == expected
    assert res.counts["candidates"] == 9
    assert res.counts["accepted"] == 9 - sum(expected.values()) == len(res.poses)
    st.oriented = True


def test_grid_combinations_and_orientation_kept(mesh_structure):
    conf = PosegenConfig(depth_offsets=(-4, 2, 0.5), standoff_offsets=(10, -1.8, 0.5), standoff_scales=(1.25,),
                         orientation="keep")
    src = source_poses()
    res = generate_poses(conf, src, CAMERA, mesh_structure)
    # 4 depths × 5 standoff variations − the unchanged pose = 19 candidates per source pose
    assert res.counts["candidates"] == 9 * 19
    assert sum(res.counts[r] for r in REASONS) + res.counts["accepted"] == res.counts["candidates"]
    idx = src.index()
    for k, name in enumerate(res.poses.images):
        s = idx[res.extra["source_image"][k]]
        assert np.allclose(res.poses.quats[k], src.quats[s])              # orientation kept
        d = src.positions[s] - res.poses.positions[k]
        dz = float(res.extra["depth_offset"][k])
        assert d[2] == pytest.approx(dz, abs=1e-9)                         # deeper by δ: z' = z − δ
        assert name.startswith(res.extra["source_image"][k][:-4] + "_v")
    assert len(set(res.poses.images)) == len(res.poses)


def test_measured_standoff_scale():
    wall = trimesh.creation.box((0.2, 20, 20))
    wall.apply_translation([0.1, 0, -5])                                   # face at x = 0
    st = Structure.from_trimesh(wall)
    T = look_at([-2.0, 0.0, -5.0], [0.0, 0.0, -5.0])
    p, q = T_to_pose(T[None])
    src = Poses(["a.png"], [0], p, q)
    res = generate_poses(PosegenConfig(standoff_scales=(1.5, 0.5), volume_margin=2.0), src, CAMERA, st)
    assert res.counts["accepted"] == 2
    x = sorted(res.poses.positions[:, 0])
    assert x == pytest.approx([-3.0, -1.0], abs=1e-4)                      # 2 m × 1.5 and × 0.5
    assert sorted(float(v) for v in res.extra["standoff_m"]) == pytest.approx([1.0, 3.0], abs=1e-4)


def test_random_seed_and_count(mesh_structure):
    kw = dict(depth_offsets=(-0.5, 0.5), standoff_offsets=(-0.5, 0.5), mode="random", per_pose=6)
    a = generate_poses(PosegenConfig(**kw, seed=1), source_poses(), CAMERA, mesh_structure)
    b = generate_poses(PosegenConfig(**kw, seed=1), source_poses(), CAMERA, mesh_structure)
    c = generate_poses(PosegenConfig(**kw, seed=2), source_poses(), CAMERA, mesh_structure)
    assert a.counts["candidates"] == 9 * 6
    assert np.array_equal(a.poses.positions, b.poses.positions)
    assert not np.array_equal(a.poses.positions[:5], c.poses.positions[:5])
    assert np.all(np.abs(a.poses.positions[:, 2] + 3.5) <= 0.5 + 1e-9)
    capped = generate_poses(PosegenConfig(**kw, seed=1, count=10), source_poses(), CAMERA, mesh_structure)
    assert len(capped.poses) == 10 and capped.counts["capped"] == a.counts["accepted"] - 10
    assert set(capped.poses.images) <= set(a.poses.images)


def test_main_writes_csv_report_and_skips(tmp_path):
    mesh, ds = write_scene(tmp_path)
    conf = PosegenConfig(depth_offsets=(0.5,), standoff_offsets=(0.5,))
    out = main(conf, ds, tmp_path / "p.csv", mesh=mesh)
    poses, extra = read_poses_csv(out, keep_extra=True)
    rep = json.loads(out.with_suffix(".json").read_text())
    assert len(poses) == rep["counts"]["written"] == 24 and rep["counts"]["unmapped_view"] == 3
    assert set(extra["source_image"]) <= {f"cam_{k}.png" for k in range(8)}
    mtime = out.stat().st_mtime_ns
    main(conf, ds, out, mesh=mesh)
    assert out.stat().st_mtime_ns == mtime                               # same arguments: skipped
    copy = tmp_path / "elsewhere" / "copy.ply"
    copy.parent.mkdir()
    copy.write_bytes(mesh.read_bytes())
    main(conf, ds, out, mesh=copy)
    assert out.stat().st_mtime_ns == mtime                               # the same content elsewhere: skipped
    pillar_mesh().apply_translation([0.0, 0.0, -1.0]).export(mesh)     # new content, same path
    from nvsaug.stage import StageError

    with pytest.raises(StageError, match="--overwrite"):                # other inputs: replaced only when asked
        main(conf, ds, out, mesh=mesh)
    assert out.stat().st_mtime_ns == mtime
    main(conf, ds, out, mesh=mesh, overwrite=True)
    assert out.stat().st_mtime_ns != mtime                               # recomputed
    with pytest.raises(ValueError, match="nothing to vary"):
        PosegenConfig()
    with pytest.raises(DatasetError, match="mesh file not found"):
        main(conf, ds, tmp_path / "q.csv", mesh=tmp_path / "nope.ply")


def test_cli(tmp_path):
    from typer.testing import CliRunner

    from nvsaug.cli import app

    mesh, ds = write_scene(tmp_path)
    r = CliRunner().invoke(app, ["posegen", str(ds), "--mesh", str(mesh), "--out", str(tmp_path / "p.csv"),
                                 "--depth-offsets", "-4,0.5", "--standoff-offsets", "-0.5,0.5"])
    assert r.exit_code == 0, r.output
    assert "above_water" in r.output
    rep = json.loads((tmp_path / "p.json").read_text())
    assert rep["counts"]["above_water"] == 27 and rep["config"]["depth_offsets"] == [-4.0, 0.5]


def test_the_altimeter_lowers_a_seabed_the_structure_puts_too_high(mesh_structure, tmp_path):
    """Sparse points of a turbid run end above the seabed; the altimeter measures it. A dataset whose sensors.csv
    says the seabed is 2 m below the structure's estimate lets 1.2 m deeper poses through (0.32 m above the
    structure's seabed: too low there), and the report names where the seabed came from."""
    from nvsaug.dataset import DatasetMeta, read_dataset, write_dataset_files, write_sensors_csv
    from nvsaug.posegen.core import altimeter_seabed

    src = source_poses()
    write_dataset_files(tmp_path, DatasetMeta(name="t", kind="camera", camera=CAMERA), src)
    ds = read_dataset(tmp_path, check_images=False)
    assert altimeter_seabed(ds) is None                                     # no sensors.csv
    floor = mesh_structure.seabed_z - 2.0
    ranges = src.positions[:, 2] - floor
    ranges[0] = np.nan                                                       # a frame without a reading
    write_sensors_csv(tmp_path / "sensors.csv", {"image": src.images, "t_ns": list(src.t_ns),
                                                 "altimeter_range": list(ranges)})
    ds = read_dataset(tmp_path, check_images=False)
    assert altimeter_seabed(ds) == pytest.approx(floor)
    conf = PosegenConfig(depth_offsets=(1.2,))
    plain = generate_poses(conf, src, CAMERA, mesh_structure)
    hinted = generate_poses(conf, src, CAMERA, mesh_structure, seabed_hint=altimeter_seabed(ds))
    assert plain.counts["too_low"] == 9 and plain.info["seabed_from"] == "structure"
    assert hinted.counts["too_low"] == 0 and hinted.info["seabed_from"] == "altimeter"
    # a hint above the structure's seabed does not raise it
    assert generate_poses(conf, src, CAMERA, mesh_structure, seabed_hint=floor + 5).info["seabed_from"] == "structure"
