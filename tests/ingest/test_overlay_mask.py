"""Static-overlay masks: ``nvsaug ingest`` finds a burned-in clock and a fixed occluder
(``nvsaug synth --overlay``) and writes ``images_mask.png``; a normal run gets none; ``--mask FILE|none``."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from nvsaug.ingest import IngestConfig, main
from nvsaug.mask import MASK_NAME, MaskError, read_dataset_mask
from nvsaug.synth.overlay import overlay_regions


def _far_from(region: np.ndarray, px: int) -> np.ndarray:
    return cv2.dilate(region.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)) == 0


def test_detected_mask_covers_clock_and_occluder(overlay_dataset):
    keep = read_dataset_mask(overlay_dataset, 320, 240)
    assert keep is not None
    masked = ~keep
    reg = overlay_regions(320, 240)
    for name, r in reg.items():
        assert masked[r].mean() > 0.8, (name, masked[r].mean())
    # elsewhere (beyond the few-pixel dilation of the mask) almost nothing
    far = _far_from(reg["clock"] | reg["occluder"], 5)
    assert masked[far].mean() < 0.01, masked[far].mean()
    meta = json.loads((overlay_dataset / "dataset.json").read_text())
    m = meta["provenance"]["mask"]
    assert m["file"] == MASK_NAME and m["method"] == "detected" and 0.05 < m["masked_share"] < 0.3
    rep = json.loads((overlay_dataset / "ingest_report.json").read_text())
    assert rep["mask"]["masked_share"] == pytest.approx(m["masked_share"])


def test_normal_run_gets_no_mask(basin_dataset):
    """The 20 s clear-basin run (open water above a slowly passing structure) has no static overlay."""
    keep = read_dataset_mask(basin_dataset, 320, 240)
    assert keep is None or (~keep).mean() < 0.005
    m = json.loads((basin_dataset / "dataset.json").read_text())["provenance"].get("mask")
    assert m is not None and m["method"] == "detected" and m["masked_share"] < 0.005


def test_mask_file_overrides_and_none(synth_overlay_run, tmp_path):
    given = np.full((240, 320), 255, np.uint8)
    given[:40, :60] = 0
    f = tmp_path / "my_mask.png"
    cv2.imwrite(str(f), given)
    ds = main(IngestConfig(mask=str(f)), synth_overlay_run, tmp_path / "ds_file", quiet=True)
    keep = read_dataset_mask(ds, 320, 240)
    assert np.array_equal(keep, given > 0)
    m = json.loads((ds / "dataset.json").read_text())["provenance"]["mask"]
    assert m["method"] == "file" and m["source"] == str(f.resolve())
    ds = main(IngestConfig(mask="none"), synth_overlay_run, tmp_path / "ds_none", quiet=True)
    assert not (ds / MASK_NAME).exists()
    assert "mask" not in json.loads((ds / "dataset.json").read_text())["provenance"]


def test_bad_mask_file_is_one_line_naming_it(synth_overlay_run, tmp_path):
    f = tmp_path / "small.png"
    cv2.imwrite(str(f), np.full((10, 10), 255, np.uint8))
    with pytest.raises(MaskError, match=r"small\.png: mask is 10x10 but the frames are 320x240"):
        main(IngestConfig(mask=str(f)), synth_overlay_run, tmp_path / "ds", quiet=True)
    with pytest.raises(MaskError, match="not found"):
        main(IngestConfig(mask=str(tmp_path / "missing.png")), synth_overlay_run, tmp_path / "ds2", quiet=True)
    assert not (tmp_path / "ds").exists()
