"""Hostile files: confined image names, no code on load, bounded image decodes, one error boundary."""

import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from nvsaug.cli import app
from nvsaug.dataset import DatasetError, read_dataset, read_poses_csv, read_split
from nvsaug.files import confined_path
from nvsaug.files import CheckpointError, ImageError, decode_image, torch_load, torch_save_atomic
from tests.core.test_dataset import _rewrite_row, make_dataset

BAD_NAMES = [
    ("../escape.png", "'..' component"),
    ("/tmp/abs_escape.png", "absolute path"),
    ("a\\b.png", "backslash"),
    ("a\x00b.png", "NUL"),
    ("sub/../../x.png", "'..' component"),
    ("./x.png", "'.' component"),
]


# -- 1. confined names ------------------------------------------------------------------------------------


@pytest.mark.parametrize("name,why", BAD_NAMES)
def test_poses_csv_refuses_names_leaving_images(tmp_path, name, why):
    root = make_dataset(tmp_path / "d")
    _rewrite_row(root, 2, "image", name)
    with pytest.raises(DatasetError, match=rf"poses\.csv, row 2, column 'image': image name .*{why}"):
        read_poses_csv(root / "poses.csv")


def test_symlinked_parent_folder_is_refused(tmp_path):
    root = make_dataset(tmp_path / "d")
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "x.png").write_bytes((root / "images" / "1700000000000000000.png").read_bytes())
    (root / "images" / "sub").symlink_to(outside, target_is_directory=True)
    _rewrite_row(root, 1, "image", "sub/x.png")
    (root / "images" / "1700000000000000000.png").unlink()
    read_poses_csv(root / "poses.csv")  # lexically fine: the folder is only known with the dataset
    with pytest.raises(DatasetError, match=r"row 1, column 'image': .*resolves outside"):
        read_dataset(root)
    # a file that is itself a link (recon and merge link images) stays allowed
    (root / "images" / "sub").unlink()
    (root / "images" / "sub").mkdir()
    (root / "images" / "sub" / "x.png").symlink_to(outside / "x.png")
    assert read_dataset(root).image_path("sub/x.png").is_file()


def test_split_files_are_checked_too(tmp_path):
    root = make_dataset(tmp_path / "d")
    (root / "splits").mkdir()
    (root / "splits" / "train.txt").write_text("1700000000000000000.png\n../../etc/passwd\n")
    with pytest.raises(DatasetError, match=r"train\.txt, row 2, column 'image'"):
        read_split(root, "train")
    with pytest.raises(DatasetError, match=r"train\.txt, row 2"):
        read_dataset(root)


def test_confined_path_refuses_to_leave_out(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    assert confined_path(out, "images/a/b.png") == out / "images" / "a" / "b.png"
    for bad, _ in BAD_NAMES:
        with pytest.raises(DatasetError, match="refusing to write"):
            confined_path(out, bad)
    (out / "images").symlink_to(tmp_path, target_is_directory=True)
    with pytest.raises(DatasetError, match="symlinked folder"):
        confined_path(out, "images/x.png")


# -- 2. no code on load -------------------------------------------------------------------------------------


class _Evil:
    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):  # unpickling this would create the marker file
        return (open, (self.marker, "w"))


def _evil_pt(path: Path, marker: Path) -> Path:
    torch.save({"config": _Evil(marker), "model": {}, "box": {}, "n_images": 1}, path)
    assert not marker.exists()
    return path


def test_pickle_is_refused_and_its_code_never_runs(tmp_path):
    marker = tmp_path / "PWNED"
    evil = _evil_pt(tmp_path / "evil.pt", marker)
    with pytest.raises(CheckpointError, match="refused to load.*pickled Python objects"):
        torch_load(evil)
    assert not marker.exists()
    # a pose model folder and a field folder holding it
    from nvsaug.trainers.checkpoint import read_checkpoint

    (tmp_path / "MODEL").mkdir()
    _evil_pt(tmp_path / "MODEL" / "model.pt", marker)
    with pytest.raises(CheckpointError, match="refused"):
        read_checkpoint(tmp_path / "MODEL")
    field = tmp_path / "FIELD"
    field.mkdir()
    (field / "config.json").write_text("{}")
    _evil_pt(field / "field.pt", marker)
    r = CliRunner().invoke(app, ["render-views", "--field", str(field), "--poses", str(tmp_path / "p.csv"),
                                 "--out", str(tmp_path / "D4")])
    assert r.exit_code == 2 and "refused to load" in r.output, r.output
    assert len(r.output.strip().splitlines()) == 1
    assert not marker.exists()


def test_weights_only_round_trip_and_plain_containers(tmp_path):
    obj = {"format": "x/1", "config": {"a": (1, 2), "b": np.float32(0.5), "p": Path("/x")},
           "w": torch.arange(3), "arr": np.ones(2)}
    torch_save_atomic(obj, tmp_path / "ok.pt")
    back = torch_load(tmp_path / "ok.pt")
    assert back["config"] == {"a": (1, 2), "b": 0.5, "p": "/x"} and torch.equal(back["w"], torch.arange(3))
    with pytest.raises(TypeError, match="weights-only"):
        torch_save_atomic({"x": object()}, tmp_path / "no.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    with pytest.raises(CheckpointError, match="cannot read"):
        torch_load(tmp_path / "junk.pt")


# -- 3. untrusted images ------------------------------------------------------------------------------------


def _png_header_only(w: int, h: int) -> bytes:
    """A PNG whose header claims w×h (no pixel data worth decoding)."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\x00" * 16)) + chunk(b"IEND", b""))


def test_oversized_image_is_refused_before_decoding(tmp_path, monkeypatch):
    import cv2

    calls = []
    real = cv2.imdecode
    monkeypatch.setattr(cv2, "imdecode", lambda *a: calls.append(1) or real(*a))
    bomb = tmp_path / "bomb.png"
    bomb.write_bytes(_png_header_only(20_000, 20_000))  # 400 MP claimed in 80 bytes
    with pytest.raises(ImageError, match=r"bomb\.png: image is 20000x20000 = 400\.0 MP, over the 100\.0 MP"):
        decode_image(bomb)
    assert calls == []
    # the limit is an option: a real 16×12 image under a 100-pixel limit
    root = make_dataset(tmp_path / "d")
    ds = read_dataset(root)
    name = ds.poses.images[0]
    assert ds.load_image(name).shape == (12, 16, 3)
    monkeypatch.setenv("NVSAUG_MAX_IMAGE_PIXELS", "100")
    with pytest.raises(ImageError, match="over the 0.0 MP"):
        ds.load_image(name)
    from nvsaug.trainers.data import load_images

    with pytest.raises(DatasetError, match="decoded-size limit"):
        load_images([ds.image_path(name)], 16)
    assert len(calls) == 1  # only the image under the default limit was decoded


def test_truncated_and_garbage_images_are_clear_errors(tmp_path):
    root = make_dataset(tmp_path / "d")
    p = root / "images" / read_dataset(root).poses.images[0]
    data = p.read_bytes()
    p.write_bytes(data[: len(data) - 20])
    with pytest.raises(ImageError, match="truncated"):
        read_dataset(root).load_image(p.name)
    p.write_bytes(b"GIF89a garbage")
    with pytest.raises(ImageError, match="not a readable image"):
        read_dataset(root).load_image(p.name)


# -- 4. one error boundary ------------------------------------------------------------------------------------


def test_known_errors_are_one_line_exit_2(tmp_path):
    root = make_dataset(tmp_path / "d")
    _rewrite_row(root, 3, "qw", "3.0")
    r = CliRunner().invoke(app, ["validate", str(root)])
    assert r.exit_code == 2, r.output
    assert r.output.strip().splitlines() == [r.output.strip()]
    assert "poses.csv, row 3, column 'qw'" in r.output and "Traceback" not in r.output
    r = CliRunner().invoke(app, ["train-field", str(tmp_path / "missing"), "--out", str(tmp_path / "F")])
    assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1 and "missing" in r.output
    r = CliRunner().invoke(app, ["synth", "basin", "--out", str(tmp_path / "s"), "--seconds", "-1"])
    assert r.exit_code == 2 and r.output.strip() == "nvsaug synth failed: seconds must be > 0, got -1.0"


def test_unexpected_errors_are_one_line_with_a_debug_hint(tmp_path, monkeypatch):
    import nvsaug.dataset

    def boom(*a, **k):
        raise KeyError("bug")

    monkeypatch.setattr(nvsaug.dataset, "read_dataset", boom)
    r = CliRunner().invoke(app, ["validate", str(tmp_path)])
    assert r.exit_code == 1 and len(r.output.strip().splitlines()) == 1
    assert "unexpected error KeyError" in r.output and "rerun with --debug for the traceback" in r.output
    r = CliRunner().invoke(app, ["--debug", "validate", str(tmp_path)])
    assert isinstance(r.exception, KeyError)
    monkeypatch.setenv("NVSAUG_DEBUG", "1")
    assert isinstance(CliRunner().invoke(app, ["validate", str(tmp_path)]).exception, KeyError)


# -- the one PLY reader/writer --------------------------------------------------------------------------------


def test_ply_round_trip_ascii_and_bad_files(tmp_path):
    from nvsaug.ply import read_ply, write_ply

    xyz = np.array([[0.0, 1.0, 2.0], [-1.5, 0.25, 3.0]])
    rgb = np.array([[255, 0, 10], [1, 2, 3]], np.uint8)
    xyz2, rgb2 = read_ply(write_ply(tmp_path / "a.ply", xyz, rgb))
    np.testing.assert_array_equal(xyz2, xyz)
    np.testing.assert_array_equal(rgb2, rgb)
    (tmp_path / "b.ply").write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
                                    "property float z\nend_header\n1 2 3\n4 5 6\n")
    xyz3, rgb3 = read_ply(tmp_path / "b.ply")
    assert xyz3.tolist() == [[1, 2, 3], [4, 5, 6]] and rgb3 is None
    data = (tmp_path / "a.ply").read_bytes()
    (tmp_path / "c.ply").write_bytes(data[:-5])
    with pytest.raises(DatasetError, match=r"c\.ply: truncated"):
        read_ply(tmp_path / "c.ply")
    (tmp_path / "d.ply").write_bytes(b"\x89PNG not a ply")
    with pytest.raises(DatasetError, match="not a PLY file"):
        read_ply(tmp_path / "d.ply")
