import json

import numpy as np
import pytest

from nvsaug.augment.merge import MergeConfig, merge, split
from nvsaug.augment.render_views import RendererSpec, RenderViewsConfig, main
from nvsaug.dataset import Camera, DatasetError, DatasetMeta, read_dataset, read_poses_csv, write_dataset_files
from nvsaug.posegen.core import PosegenConfig


@pytest.fixture(scope="module")
def d4(pillar, tmp_path_factory):
    mesh, d1 = pillar
    return main(RenderViewsConfig(width=32, height=24), tmp_path_factory.mktemp("m") / "D4",
                RendererSpec("mesh", str(mesh)), source=d1, posegen=PosegenConfig(depth_offsets=(0.5,)),
                progress=False)


def test_merge_provenance_unique_names(pillar, d4, tmp_path):
    _, d1 = pillar
    out = merge([d1, d4, d1], tmp_path / "TRAIN")
    ds = read_dataset(out)
    n1, n4 = len(read_dataset(d1).poses), len(read_dataset(d4).poses)
    assert len(ds.poses) == 2 * n1 + n4 == len(set(ds.poses.images))
    assert ds.meta.kind == "nvs"                                        # contains synthesised views
    _, ex = read_poses_csv(out / "poses.csv", keep_extra=True)
    assert sorted(set(ex["dataset"])) == ["D1", "D1_2", "D4"]
    for name, tag, orig in zip(ds.poses.images, ex["dataset"], ex["dataset_image"]):
        assert name == f"{tag}__{orig}"
        src = d4 if tag == "D4" else d1
        assert (out / "images" / name).read_bytes() == (src / "images" / orig).read_bytes()
    k = ds.poses.images.index("D4__" + read_dataset(d4).poses.images[0])
    assert ex["dataset_kind"][k] == "nvs" and ex["source_image"][k].startswith("cam_")  # D4's columns kept
    assert np.allclose(ds.poses.positions[k], read_dataset(d4).poses.positions[0])
    prov = json.loads((out / "provenance.json").read_text())
    assert [i["tag"] for i in prov["inputs"]] == ["D1", "D4", "D1_2"]
    assert prov["inputs"][1]["provenance"]["renderer"]["kind"] == "mesh"
    with pytest.raises(FileExistsError):
        merge([d1], tmp_path / "TRAIN")


def test_merge_refuses_other_camera(pillar, tmp_path):
    _, d1 = pillar
    ds = read_dataset(d1)
    odd = tmp_path / "ODD"
    import shutil

    shutil.copytree(d1 / "images", odd / "images")
    cam = Camera(64, 48, 80.0, 80.0, 31.5, 23.5)
    write_dataset_files(odd, DatasetMeta("ODD", "camera", cam), ds.poses)
    with pytest.raises(DatasetError, match="allow-mixed-cameras"):
        merge([d1, odd], tmp_path / "M")
    assert not (tmp_path / "M").exists()
    merge([d1, odd], tmp_path / "M", MergeConfig(allow_mixed_cameras=True, link="copy"))
    assert read_dataset(tmp_path / "M").meta.kind == "camera"


def test_splits_random_and_by_dataset(pillar, d4, tmp_path):
    _, d1 = pillar
    out = merge([d1, d4], tmp_path / "TRAIN")
    n = len(read_dataset(out).poses)
    sp = split(out, "random", seed=3)
    assert [len(sp[k]) for k in ("train", "val", "test")] == [round(0.6 * n), round(0.2 * n),
                                                              n - round(0.6 * n) - round(0.2 * n)]
    assert sorted(sp["train"] + sp["val"] + sp["test"]) == sorted(read_dataset(out).poses.images)
    ds = read_dataset(out)
    assert ds.split("val") == sp["val"]
    sp = split(out, "by-dataset", test_datasets=("D1",), val_fraction=0.25, seed=0)
    assert all(s.startswith("D1__") for s in sp["test"]) and len(sp["test"]) == 9
    assert all(s.startswith("D4__") for s in sp["train"] + sp["val"]) and len(sp["val"]) > 0
    with pytest.raises(ValueError, match="no dataset tagged"):
        split(out, "by-dataset", test_datasets=("D9",))
    with pytest.raises(DatasetError, match="needs a merged"):
        split(d4, "by-dataset", test_datasets=("D4",))


def test_cli_merge_split(pillar, d4, tmp_path):
    from typer.testing import CliRunner

    from nvsaug.cli import app

    _, d1 = pillar
    r = CliRunner().invoke(app, ["merge", str(d1), str(d4), "--out", str(tmp_path / "T"), "--splits", "random"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "T" / "splits" / "test.txt").is_file()
    r = CliRunner().invoke(app, ["split", str(tmp_path / "T"), "--mode", "by-dataset", "--test", "D4"])
    assert r.exit_code == 0, r.output
    assert "test 8" in r.output


def test_merge_carries_the_static_overlay_mask(pillar, d4, tmp_path):
    """A real set with images_mask.png merged with renders of another size: the merged set has the mask, resized to
    its camera, so the renders are masked where the real frames show their overlay."""
    import shutil

    import cv2

    _, d1 = pillar
    masked = tmp_path / "D1m"
    shutil.copytree(d1, masked, symlinks=True)
    cam = read_dataset(masked).meta.camera
    keep = np.full((cam.height, cam.width), 255, np.uint8)
    keep[: cam.height // 4, : cam.width // 2] = 0
    cv2.imwrite(str(masked / "images_mask.png"), keep)
    out = merge([masked, d4], tmp_path / "TRAIN")
    got = cv2.imread(str(out / "images_mask.png"), cv2.IMREAD_GRAYSCALE)
    assert got.shape == (cam.height, cam.width)
    assert got[: cam.height // 4, : cam.width // 2].max() == 0 and got[cam.height // 2:].min() == 255
    assert not (merge([d1, d4], tmp_path / "PLAIN") / "images_mask.png").exists()
