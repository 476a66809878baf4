"""The QA report end to end on the analytic self-test scene (nvsaug.qa.selftest) with planted problems."""

import json
import re

import numpy as np
import pytest

from nvsaug.dataset import read_dataset
from nvsaug import metrics as M
from nvsaug.qa.config import QAConfig
from nvsaug.qa.report import main
from nvsaug.qa.selftest import FakeRenderer
from tests.qa.conftest import html_refs


def test_html_references_only_existing_files(qa_full):
    p = html_refs(qa_full["html"])
    assert p.imgs >= 12
    for ref in p.refs:
        assert not re.match(r"^[a-z]+://", ref), f"external reference {ref}"
        assert not ref.startswith("/"), f"absolute path {ref}"
        assert (qa_full["out"] / ref).is_file(), f"report.html references missing {ref}"
    # every plot listed in report.json exists and is a PNG
    for rel in qa_full["rep"]["plots"].values():
        if rel:
            assert (qa_full["out"] / rel).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_report_json_is_strict_json(qa_full):
    def bad(x):
        raise ValueError(f"non-finite number {x} in report.json")

    json.loads((qa_full["out"] / "report.json").read_text(), parse_constant=bad)


def test_fidelity_numbers_match_skimage(qa_full, qa_scene):
    from skimage.metrics import peak_signal_noise_ratio, structural_similarity

    rep = qa_full["rep"]
    fid = rep["fidelity"]
    assert fid["available"] and fid["lpips"].startswith("not computed: no weights")
    real = read_dataset(qa_scene["real"])
    test_names = real.split("test")
    rows = fid["frames"]
    assert [r["image"] for r in rows] == test_names          # held-out frames = splits/test.txt
    assert fid["datasets"]["real"]["frames_source"] == "splits/test.txt"
    fake = FakeRenderer(qa_scene["scene"], blur_sigma=1.0, brightness=0.03)
    T = real.poses.matrices()
    idx = real.poses.index()
    for r in rows:
        a = M.to_float(real.load_image(r["image"]))
        b = fake.render(T[idx[r["image"]]], real.meta.camera).rgb
        assert r["psnr_db"] == pytest.approx(peak_signal_noise_ratio(a, b, data_range=1.0), abs=1e-4)
        assert r["ssim"] == pytest.approx(structural_similarity(a, b, channel_axis=-1, data_range=1.0), abs=1e-4)
        assert r["brightness_gap"] == pytest.approx(0.03, abs=0.01)
    med = float(np.median([r["psnr_db"] for r in rows]))
    assert fid["psnr_db"]["median"] == pytest.approx(med)
    ex = fid["examples"]
    assert ex["best"]["psnr_db"] == max(r["psnr_db"] for r in rows)
    assert ex["worst"]["psnr_db"] == min(r["psnr_db"] for r in rows)


class ReplayRenderer:
    """Returns the camera image itself (resized): PSNR must be the cap, SSIM 1."""

    def __init__(self, ds):
        self.ds, self.by_pos = ds, {tuple(np.round(p, 6)): n for n, p in zip(ds.poses.images, ds.poses.positions)}

    def render(self, T_wc, camera):
        from types import SimpleNamespace

        name = self.by_pos[tuple(np.round(T_wc[:3, 3], 6))]
        img = M.to_float(M.resize(self.ds.load_image(name), camera.width, camera.height))
        return SimpleNamespace(rgb=img, depth=None, accumulation=None, depth_std=None)


def test_render_equal_to_the_frame_gives_capped_psnr(qa_scene, tmp_path):
    ds = read_dataset(qa_scene["real"])
    conf = QAConfig(stats_width=96, fidelity_max_frames=3, psnr_cap_db=80.0)
    main(conf, [qa_scene["real"]], tmp_path, field=ReplayRenderer(ds))
    rep = json.loads((tmp_path / "report.json").read_text())
    assert [r["psnr_db"] for r in rep["fidelity"]["frames"]] == [80.0] * 3
    assert all(r["ssim"] == pytest.approx(1.0) for r in rep["fidelity"]["frames"])


def test_planted_flags_are_found_with_reasons(qa_full, qa_scene):
    items = qa_full["rep"]["flags"]["items"]
    got = {(f["dataset"], f["image"], f["flag"]) for f in items}
    real = read_dataset(qa_scene["real"]).poses.images
    want = {("real", real[7], "blurred"), ("gen", "000002.png", "low_confidence"),
            ("gen", "000005.png", "near_empty"), ("gen", "000009.png", "duplicate"),
            ("gen", "000014.png", "floaters")}
    assert got == want, got ^ want
    reasons = {(f["image"], f["flag"]): f["reason"] for f in items}
    assert "000008.png" in reasons[("000009.png", "duplicate")]
    assert "median" in reasons[(real[7], "blurred")]
    assert "flat image" in reasons[("000005.png", "near_empty")]
    gen = qa_full["rep"]["flags"]["datasets"]["gen"]
    assert gen["flagged_images"] == 4 and gen["flagged_fraction"] == pytest.approx(4 / 24)


def test_registration_residuals_and_outliers(qa_full, qa_scene):
    reg = qa_full["rep"]["registration"]
    names = read_dataset(qa_scene["real"]).poses.images
    assert reg["registered_fraction"] == pytest.approx(29 / 30)
    assert reg["reprojection_error_px"] == pytest.approx(0.42)
    assert reg["alignment_scale"] == 1.0
    r = reg["residuals"]
    assert r["frames_compared"] == 29 and r["unregistered"] == [names[-1]]
    assert [o["image"] for o in r["outliers"]] == [names[11]]
    assert r["outliers"][0]["residual_m"] == pytest.approx(1.5, abs=0.15)
    assert r["position_m"]["median"] < 0.1                       # 3 cm noise per axis
    assert len(r["frames"]) == 29 and r["frames"][0]["t_s"] == 0.0


def test_coverage_standoff_depth_and_structure(qa_full, qa_scene):
    cov = qa_full["rep"]["coverage"]
    real = read_dataset(qa_scene["real"])
    d = cov["datasets"]["real"]
    assert d["depth"]["median"] == pytest.approx(5.0)
    # standoff = distance to the wall y = 4 along the optical axis (+y): 4 − y_camera
    st = np.array(d["standoff_per_frame"], dtype=float)
    np.testing.assert_allclose(st, 4.0 - real.poses.positions[:, 1], atol=0.05)
    assert cov["datasets"]["gen"]["standoff_per_frame"][5] is None   # looks away from the structure
    s = cov["structure"]
    # real cameras x ∈ [−2, 2] at 4 m, half-FOV tan 2/3 × 1/2: wall seen over x ∈ [−4.67, 4.67], z ∈ [−7, −3]
    assert s["seen_by_camera"] == pytest.approx(9.33 * 4.0 / 72.0, abs=0.05)
    assert s["seen_only_by_generated"] == pytest.approx(1 - s["seen_by_camera"], abs=0.02)
    assert s["seen_only_by_camera"] == 0.0


def test_image_stats_real_vs_generated(qa_full):
    cmp = qa_full["rep"]["image_statistics"]["real_vs_generated"]
    # the generated set was rendered 0.04 brighter (and has one empty frame): the gap is positive
    assert cmp["brightness"]["gap"] > 0.01
    assert cmp["sharpness_ratio"] < 0.8                            # blurred renders


def test_verdict_states_thresholds(qa_full):
    v = qa_full["rep"]["verdict"]
    by = {c["check"]: c for c in v["checks"]}
    assert by["flagged fraction of generated images"]["status"] == "fail"   # 4/24 > 0.10
    assert by["median PSNR"]["status"] == "pass"
    assert by["median LPIPS"]["status"] == "not computed"
    assert v["overall"] == "fail"
    html = qa_full["html"].read_text()
    assert "&lt;= 0.1" in html and "not computed: no weights" in html


def test_plain_camera_dataset_reports_what_it_can(qa_scene, tmp_path):
    html = main(QAConfig(stats_width=96), [qa_scene["real"]], tmp_path)
    rep = json.loads((tmp_path / "report.json").read_text())
    assert rep["registration"]["available"] is False
    assert rep["fidelity"]["note"] == "not computed: no --field FIELD given"
    assert {f["flag"] for f in rep["flags"]["items"]} == {"blurred"}
    statuses = {c["check"]: c["status"] for c in rep["verdict"]["checks"]}
    assert statuses["registered fraction"] == "not computed" and statuses["median PSNR"] == "not computed"
    assert rep["verdict"]["overall"] == "pass"
    text = html.read_text()
    assert "not computed: no --field FIELD given" in text and "not computed: no --recon RECON given" in text
    for ref in html_refs(html).refs:
        assert (tmp_path / ref).is_file()
    # the qa stage: a rerun with the same inputs is skipped; other options refuse the folder unless --overwrite
    from nvsaug.qa.report import run
    from nvsaug.stage import StageError

    st = run(QAConfig(stats_width=96), [qa_scene["real"]], tmp_path / "stage")
    m0 = (st / "report.json").stat().st_mtime_ns
    run(QAConfig(stats_width=96), [qa_scene["real"]], st)
    assert (st / "report.json").stat().st_mtime_ns == m0
    with pytest.raises(StageError, match="--overwrite"):
        run(QAConfig(stats_width=80), [qa_scene["real"]], st)
    run(QAConfig(stats_width=80), [qa_scene["real"]], st, overwrite=True)
    assert (st / "report.json").stat().st_mtime_ns != m0


def test_embedded_report_is_self_contained(qa_scene, tmp_path):
    html = main(QAConfig(stats_width=96, embed_images=True), [qa_scene["real"]], tmp_path)
    refs = html_refs(html).refs
    assert refs and all(r.startswith("data:image/png;base64,") for r in refs)


def test_tolerant_inputs(qa_scene, tmp_path):
    """Side tables, other key names in RECON/report.json, missing RECON files, a bad DATASET."""
    import shutil

    from nvsaug.dataset import DatasetError
    from nvsaug.qa.inputs import load_qa_dataset

    gen = tmp_path / "gen"
    shutil.copytree(qa_scene["gen"], gen)
    (gen / "render_stats.csv").write_text("image,mean_confidence\n000003.png,0.05\n000004.png,0.9\n")
    (gen / "poses.csv").write_text("\n".join(
        ",".join(line.split(",")[:9]) for line in (gen / "poses.csv").read_text().splitlines()) + "\n")
    q = load_qa_dataset(gen)
    assert q.stats_source == {"confidence": "render_stats.csv:mean_confidence"}
    assert q.stat("confidence")[3] == 0.05 and np.isnan(q.stat("confidence")[0])
    recon = tmp_path / "recon"
    recon.mkdir()
    (recon / "report.json").write_text(json.dumps({"num_images": 10, "num_registered": 8,
                                                   "stats": {"reprojection_error": 0.7}}))
    out = tmp_path / "out"
    main(QAConfig(stats_width=96), [gen], out, recon=recon)
    rep = json.loads((out / "report.json").read_text())
    reg = rep["registration"]
    assert reg["registered_fraction"] == pytest.approx(0.8) and reg["reprojection_error_px"] == 0.7
    assert any("alignment.json: not found" in n for n in reg["notes"])
    assert ("gen", "000003.png", "low_confidence") in {(f["dataset"], f["image"], f["flag"])
                                                       for f in rep["flags"]["items"]}
    with pytest.raises(DatasetError, match="dataset.json"):
        main(QAConfig(), [tmp_path / "nope"], tmp_path / "out2")


def test_cli_writes_the_report(qa_scene, tmp_path):
    from typer.testing import CliRunner

    from nvsaug.cli import app

    r = CliRunner().invoke(app, ["qa", str(qa_scene["real"]), str(qa_scene["gen"]), "--recon",
                                 str(qa_scene["recon"]), "--out", str(tmp_path / "rep"), "--max-images", "12"])
    assert r.exit_code == 0, r.output
    assert str(tmp_path / "rep" / "report.html") in r.output and "verdict" in r.output
    rep = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert rep["image_statistics"]["datasets"]["real"]["images"] == 12
    r = CliRunner().invoke(app, ["qa", str(tmp_path), "--out", str(tmp_path / "x")])
    flat = " ".join(re.sub(r"[│╭╮╰╯─]", " ", r.output).split())
    assert r.exit_code == 2 and "not a dataset folder" in flat and len(r.output.strip().splitlines()) == 1


def test_floater_column_decides_over_the_depth_only_test(qa_scene, tmp_path):
    """With render-views' per-image ``floater`` share (near AND unsupported), a view whose depth map is merely near
    (the planted frame 14) is not flagged, and one whose column is high is, whatever its depth map says."""
    import shutil

    from nvsaug.dataset import poses_to_csv, read_poses_csv
    from nvsaug.files import atomic_write_text

    gen = tmp_path / "gen"
    shutil.copytree(qa_scene["gen"], gen)
    poses, extra = read_poses_csv(gen / "poses.csv", keep_extra=True)
    from nvsaug.qa.config import FlagConfig

    share = FlagConfig().max_floater_share
    # 000003: above the rule; 000004: a small near unconfirmed patch (new structure seen closer), not a floater
    level = {"000003.png": share + 0.05, "000004.png": share / 2}
    extra["floater"] = [str(level.get(n, 0.0)) for n in poses.images]
    atomic_write_text(gen / "poses.csv", poses_to_csv(poses, extra))
    out = tmp_path / "qa"
    main(QAConfig(stats_width=96, fidelity_max_frames=2), [qa_scene["real"], gen], out)
    items = json.loads((out / "report.json").read_text())["flags"]["items"]
    floaters = {f["image"]: f["reason"] for f in items if f["dataset"] == "gen" and f["flag"] == "floaters"}
    assert set(floaters) == {"000003.png"}, floaters
    assert "floater" in floaters["000003.png"]


def test_trust_flags_likely_bad_views_and_counts_unconfirmed_ones(qa_scene, tmp_path):
    """``low_trust`` is the "likely below 20 dB" tier (trust < ``min_trust``); a view between it and
    ``unconfirmed_trust`` is counted as unconfirmed, not flagged, so the flagged share tracks the bad share."""
    import shutil

    from nvsaug.dataset import poses_to_csv, read_poses_csv
    from nvsaug.files import atomic_write_text
    from nvsaug.qa.config import FlagConfig

    fc = FlagConfig()
    assert fc.min_trust < fc.unconfirmed_trust
    gen = tmp_path / "gen"
    shutil.copytree(qa_scene["gen"], gen)
    poses, extra = read_poses_csv(gen / "poses.csv", keep_extra=True)
    level = {"000002.png": fc.min_trust / 2, "000005.png": (fc.min_trust + fc.unconfirmed_trust) / 2,
             "000007.png": fc.min_trust}
    extra["trust"] = [str(level.get(n, 0.9)) for n in poses.images]
    # render-views --min-trust 0.5 --low-confidence flag marks the mid tier too; with a trust column the tiers decide
    extra["low_confidence"] = ["1" if n == "000005.png" else "0" for n in poses.images]
    atomic_write_text(gen / "poses.csv", poses_to_csv(poses, extra))
    out = tmp_path / "qa"
    main(QAConfig(stats_width=96, fidelity_max_frames=2), [qa_scene["real"], gen], out)
    rep = json.loads((out / "report.json").read_text())
    low = {f["image"] for f in rep["flags"]["items"] if f["dataset"] == "gen" and f["flag"] == "low_trust"}
    assert low == {"000002.png"}, low
    assert not [f for f in rep["flags"]["items"] if f["dataset"] == "gen" and f["flag"] == "low_confidence"]
    assert rep["flags"]["datasets"]["gen"]["unconfirmed_images"] == 2
    assert rep["flags"]["datasets"]["real"]["unconfirmed_images"] is None
    html = (out / "report.html").read_text()
    assert "unconfirmed, not flagged" in html and "likely below 20 dB" in html
