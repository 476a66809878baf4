"""Cambridge and nerfstudio exports, and transforms.json import (fox)."""

import json
from pathlib import Path

import numpy as np
import pytest

from nvsaug import geometry as g
from nvsaug.dataset import read_dataset, write_splits
from nvsaug.exports import export_cambridge, export_transforms, import_transforms, read_cambridge
from tests.core.test_dataset import make_dataset

FOX = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "fox" / "transforms.json"


def test_cambridge_round_trip(tmp_path):
    root = make_dataset(tmp_path / "d", n=10)
    ds = read_dataset(root)
    names = ds.poses.images
    write_splits(root, {"train": names[:6], "val": names[6:8], "test": names[8:]})
    p_train, p_test = export_cambridge(root)
    lines = p_train.read_text().splitlines()
    assert lines[0] == "Visual Landmark Dataset V1" and lines[1].startswith("ImageFile, Camera Position")
    back = read_cambridge(p_train)
    assert back.images == [f"images/{n}" for n in names[:8]]
    idx = ds.poses.index()
    sel = [idx[n] for n in names[:8]]
    np.testing.assert_allclose(back.positions, ds.poses.positions[sel], atol=1e-8)
    assert np.max(g.quat_angle_deg(back.quats, ds.poses.quats[sel])) < 1e-5
    # the file holds the world-to-camera quaternion (NVM/Cambridge convention)
    first = np.array([float(v) for v in lines[3].split()[4:]])
    q_cw, _ = g.pose_to_colmap(ds.poses.positions[idx[names[0]]], ds.poses.quats[idx[names[0]]])
    assert g.quat_angle_deg(first, q_cw) < 1e-5
    assert len(read_cambridge(p_test)) == 2


def test_transforms_round_trip(tmp_path):
    root = make_dataset(tmp_path / "d", n=5)
    ds = read_dataset(root)
    tj = export_transforms(root)
    doc = json.loads(tj.read_text())
    T_gl = np.array(doc["frames"][0]["transform_matrix"])
    np.testing.assert_allclose(T_gl[:3, 2], -ds.poses.matrices()[0][:3, 2], atol=1e-12)  # columns 1, 2 negated
    back, missing = import_transforms(tj, tmp_path / "imported")
    assert missing == 0 and back.poses.images == ds.poses.images
    np.testing.assert_allclose(back.poses.positions, ds.poses.positions, atol=1e-12)
    assert np.max(g.quat_angle_deg(back.poses.quats, ds.poses.quats)) < 1e-6
    assert back.meta.camera.fx == ds.meta.camera.fx and back.meta.camera.width == 16


def test_import_counts_missing_images(tmp_path):
    root = make_dataset(tmp_path / "d", n=5)
    tj = export_transforms(root)
    (root / "images" / read_dataset(root).poses.images[2]).unlink()
    back, missing = import_transforms(tj, tmp_path / "imported")
    assert missing == 1 and len(back.poses) == 4


def test_import_through_a_linked_folder_keeps_the_frame_names(tmp_path):
    root = make_dataset(tmp_path / "d", n=3)
    tj = export_transforms(root)
    (tmp_path / "link").symlink_to(root, target_is_directory=True)     # a data folder reached through a link
    back, missing = import_transforms(tmp_path / "link" / tj.name, tmp_path / "imported")
    assert missing == 0 and back.poses.images == read_dataset(root).poses.images
    assert back.load_image(back.poses.images[0]).shape[:2] == (back.meta.camera.height, back.meta.camera.width)


@pytest.mark.skipif(not FOX.is_file(), reason=f"fox data not found at {FOX}")
def test_fox_import(tmp_path):
    ds, missing = import_transforms(FOX, tmp_path / "fox")
    assert (len(ds.poses), missing) == (50, 17)
    assert ds.meta.camera.width == 1080 and ds.meta.camera.height == 1920
    assert ds.meta.provenance["frames_listed"] == 67
    raw = json.loads(FOX.read_text())["frames"][0]
    assert ds.poses.images[0] == Path(raw["file_path"]).name
    np.testing.assert_allclose(ds.poses.positions[0], np.array(raw["transform_matrix"])[:3, 3])
    assert ds.load_image(ds.poses.images[0]).shape == (1920, 1080, 3)


def test_export_stage_writes_one_folder_that_points_at_the_images_and_skips_a_rerun(tmp_path):
    """``nvsaug export`` is a stage: its folder's image paths resolve to the dataset's images, a rerun with the
    same dataset and format does nothing, and a folder made from another format is refused without --overwrite."""
    from nvsaug.exports import main
    from nvsaug.stage import MARKER, StageError

    root = make_dataset(tmp_path / "d", n=6)
    out = main(root, "cambridge")
    assert out == tmp_path / "d_cambridge"
    back = read_cambridge(out / "dataset_train.txt")
    assert all((out / name).resolve().is_file() for name in back.images)   # images/<name> of the dataset
    marker = (out / MARKER).stat().st_mtime_ns
    assert main(root, "cambridge") == out and (out / MARKER).stat().st_mtime_ns == marker
    with pytest.raises(StageError, match="--overwrite"):
        main(root, "nerfstudio", out)
    main(root, "nerfstudio", out, overwrite=True)
    doc = json.loads((out / "transforms.json").read_text())
    assert not (out / "dataset_train.txt").exists()
    assert (out / doc["frames"][0]["file_path"]).resolve().is_file()
