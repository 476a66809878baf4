"""Dataset format: round trip, validation messages, splits, atomic writes."""

import json
from pathlib import Path

import numpy as np
import pytest

from nvsaug import geometry as g
from nvsaug.dataset import Camera, DatasetError, DatasetMeta, Poses, random_splits, read_dataset, read_poses_csv, write_dataset_files, write_image, write_splits
from nvsaug.files import atomic_write_text, staging_dir


def make_dataset(root: Path, n: int = 6, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    names = [f"{1_700_000_000_000_000_000 + i * 200_000_000}.png" for i in range(n)]
    poses = Poses(names, [int(nm[:-4]) for nm in names], rng.normal(size=(n, 3)),
                  g.quat_canonical(rng.normal(size=(n, 4))))
    for nm in names:
        write_image(root / "images" / nm, rng.integers(0, 255, (12, 16, 3), dtype=np.uint8))
    meta = DatasetMeta(name="tiny", kind="camera", camera=Camera(16, 12, 20.0, 20.0, 7.5, 5.5))
    write_dataset_files(root, meta, poses)
    return root


def test_round_trip(tmp_path):
    root = make_dataset(tmp_path / "d")
    ds = read_dataset(root)
    assert len(ds.poses) == 6 and ds.meta.count == 6 and ds.meta.kind == "camera"
    assert ds.poses.t_ns.dtype == np.int64 and ds.poses.t_ns[1] - ds.poses.t_ns[0] == 200_000_000
    header = (root / "poses.csv").read_text().splitlines()[0]
    assert header == "image,t_ns,x,y,z,qw,qx,qy,qz"
    ds2_root = tmp_path / "d2"
    (ds2_root / "images").mkdir(parents=True)
    for n in ds.poses.images:
        (ds2_root / "images" / n).write_bytes((root / "images" / n).read_bytes())
    write_dataset_files(ds2_root, ds.meta, ds.poses)
    ds2 = read_dataset(ds2_root)
    np.testing.assert_array_equal(ds2.poses.positions, ds.poses.positions)  # repr(float) is exact
    np.testing.assert_allclose(ds2.poses.quats, ds.poses.quats, atol=1e-15)  # re-normalised only
    assert ds.load_image(ds.poses.images[0]).shape == (12, 16, 3)
    meta = json.loads((root / "dataset.json").read_text())
    assert meta["schema_version"] == 1 and meta["world_frame"] == "ENU" and "tool_version" in meta["provenance"]
    assert np.allclose(meta["T_body_camera"], g.DEFAULT_T_BODY_CAMERA)


def _rewrite_row(root, row, col, value):
    lines = (root / "poses.csv").read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[row].split(",")
    cells[header.index(col)] = value
    lines[row] = ",".join(cells)
    (root / "poses.csv").write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    "col,value,msg",
    [("x", "abc", "expected a number"), ("qz", "nan", "finite"), ("t_ns", "1.5e9", "integer number of nanoseconds"),
     ("qw", "3.0", "unit quaternion")],
)
def test_errors_name_file_row_column(tmp_path, col, value, msg):
    root = make_dataset(tmp_path / "d")
    _rewrite_row(root, 3, col, value)
    with pytest.raises(DatasetError) as e:
        read_dataset(root)
    s = str(e.value)
    assert "poses.csv" in s and "row 3" in s and f"column '{col}'" in s and msg in s


def test_missing_column_duplicate_and_missing_image(tmp_path):
    root = make_dataset(tmp_path / "d")
    text = (root / "poses.csv").read_text().replace(",qz", ",qq", 1)
    (root / "poses.csv").write_text(text)
    with pytest.raises(DatasetError, match=r"row 0.*column 'qz'"):
        read_dataset(root)
    root = make_dataset(tmp_path / "e")
    first = (root / "poses.csv").read_text().splitlines()[1].split(",")[0]
    _rewrite_row(root, 2, "image", first)
    with pytest.raises(DatasetError, match=r"row 2.*duplicate image name"):
        read_dataset(root)
    root = make_dataset(tmp_path / "f")
    victim = sorted((root / "images").iterdir())[4]
    victim.unlink()
    with pytest.raises(DatasetError, match=rf"row 5, column 'image'.*{victim.name}.*not found"):
        read_dataset(root)


def test_meta_errors(tmp_path):
    root = make_dataset(tmp_path / "d")
    meta = json.loads((root / "dataset.json").read_text())
    meta["kind"] = "rendered"
    (root / "dataset.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="kind must be one of"):
        read_dataset(root)
    meta["kind"] = "nvs"
    del meta["camera"]["fx"]
    (root / "dataset.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="camera.fx"):
        read_dataset(root)
    meta["camera"]["fx"] = 20.0
    meta["count"] = 99
    (root / "dataset.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="count is 99"):
        read_dataset(root)


def test_poses_without_image_and_t_ns_are_numbered(tmp_path):
    p = tmp_path / "poses.csv"
    p.write_text("x,y,z,qw,qx,qy,qz\n0,0,-1,1,0,0,0\n1,0,-1,1,0,0,0\n")
    poses = read_poses_csv(p, require=("x", "y", "z", "qw", "qx", "qy", "qz"))
    assert poses.images == ["000000.png", "000001.png"] and list(poses.t_ns) == [0, 1]


def test_splits(tmp_path):
    root = make_dataset(tmp_path / "d", n=10)
    names = read_dataset(root).poses.images
    sp = random_splits(names, seed=1)
    assert [len(sp[k]) for k in ("train", "val", "test")] == [6, 2, 2]
    assert sorted(sum(sp.values(), [])) == sorted(names)
    write_splits(root, sp)
    assert read_dataset(root).split("val") == sp["val"]
    write_splits(root, {"test": ["nope.png"]})
    with pytest.raises(DatasetError, match="test.txt, row 1.*not in poses.csv"):
        read_dataset(root)


def test_camera_scaling_keeps_pixel_centres():
    cam = Camera(640, 480, 500.0, 500.0, 319.5, 239.5)
    s = cam.scaled(320, 240)
    assert (s.fx, s.fy, s.cx, s.cy) == (250.0, 250.0, 159.5, 119.5)


def test_atomic_writes_leave_nothing_half_written(tmp_path):
    target = tmp_path / "a.txt"
    atomic_write_text(target, "old")
    out = tmp_path / "ds"
    out.mkdir()
    (out / "keep.txt").write_text("previous result")
    with pytest.raises(RuntimeError):
        with staging_dir(out, overwrite=True) as tmp:
            (tmp / "partial.txt").write_text("x")
            raise RuntimeError("killed")
    assert (out / "keep.txt").read_text() == "previous result"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "ds"]  # no temp folder left
    with staging_dir(out, overwrite=True) as tmp:
        (tmp / "new.txt").write_text("y")
    assert [p.name for p in out.iterdir()] == ["new.txt"]
    assert target.read_text() == "old"
