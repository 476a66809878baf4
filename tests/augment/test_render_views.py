import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

import nvsaug.augment.render_views as rv
from nvsaug.augment.render_views import RendererSpec, RenderViewsConfig, main
from nvsaug.dataset import DatasetError, Poses, read_dataset, read_poses_csv, write_poses_csv
from nvsaug.posegen.core import PosegenConfig

W, H = 24, 18
N = 8


def tree(root: Path) -> dict[str, bytes]:
    """Every file of a render-views output except the timing report and the stage marker."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name not in ("report.json", ".nvsaug-stage.json")}


@pytest.fixture(scope="module")
def field_poses(toy_field, tmp_path_factory):
    """A poses CSV of N new views in the toy basin (no image column: numbered in row order)."""
    ds, _ = toy_field
    src = read_dataset(ds).poses
    p = tmp_path_factory.mktemp("poses") / "poses.csv"
    pos = src.positions[:N] * 0.9 + np.array([0, 0, -0.1])
    poses = Poses([f"{i:06d}.png" for i in range(N)], np.zeros(N, np.int64), pos, src.quats[:N])
    text = write_poses_csv(p, poses).read_text().splitlines()
    cols = text[0].split(",")
    keep = [cols.index(c) for c in ("x", "y", "z", "qw", "qx", "qy", "qz")]
    p.write_text("\n".join(",".join(r.split(",")[k] for k in keep) for r in text) + "\n")
    return p


@pytest.fixture(scope="module")
def baseline(toy_field, field_poses, tmp_path_factory):
    """An uninterrupted serial field render of ``field_poses`` into .../a/D4."""
    _, field = toy_field
    out = tmp_path_factory.mktemp("a") / "D4"
    main(RenderViewsConfig(width=W, height=H), out, RendererSpec("field", str(field)), poses_csv=field_poses,
         progress=False)
    return out


def test_field_render_dataset_validates(baseline, toy_field, field_poses):
    ds = read_dataset(baseline)
    _, field = toy_field
    from nvsaug.render.api import load_field

    r = load_field(field)
    assert ds.meta.kind == "nvs" and len(ds.poses) == N
    assert ds.poses.images == [f"{i:06d}.png" for i in range(N)]        # numbered in row order
    cam = r.camera.scaled(W, H)
    assert (ds.meta.camera.width, ds.meta.camera.height) == (W, H)
    assert ds.meta.camera.fx == pytest.approx(cam.fx) and ds.meta.camera.cy == pytest.approx(cam.cy)
    prov = ds.meta.provenance
    assert prov["field_digest"] == r.digest and prov["counts"]["written"] == N
    _, extra = read_poses_csv(baseline / "poses.csv", keep_extra=True)
    conf = np.array(extra["confidence"], float)
    assert np.all((conf >= 0) & (conf <= 1))
    # trust is the field's multi-view support of each render, recomputable from the field
    trust = np.array(extra["trust"], float)
    assert np.all((trust >= 0) & (trust <= 1))
    T3 = ds.poses.matrices()[3]
    o3 = r.render(T3, r.camera.scaled(W, H), fine_samples=RenderViewsConfig().fine_samples)
    t3 = r.trust(T3, r.camera.scaled(W, H), o3)
    assert trust[3] == pytest.approx(t3["trust"], abs=0.05)
    floater = np.array(extra["floater"], float)                         # near ∧ unsupported share, in [0, 1]
    assert np.all((floater >= 0) & (floater <= 1)) and floater[3] == pytest.approx(t3["floater"], abs=0.05)
    # the stored depth is the field's depth in mm where opaque (rendered with render-views' settings)
    rc = RenderViewsConfig(width=W, height=H)
    assert prov["render"]["fine_samples"] == rc.fine_samples == 16
    out = r.render(ds.poses.matrices()[3], cam, fine_samples=rc.fine_samples, coarse_stride=rc.coarse_stride)
    d = cv2.imread(str(baseline / "depth" / "000003.png"), cv2.IMREAD_UNCHANGED)
    assert d.dtype == np.uint16 and d.shape == (H, W)
    ok = out.accumulation >= 0.5
    assert np.allclose(d[ok], np.round(out.depth[ok] * 1000), atol=1)
    assert np.all(d[~ok] == 0)
    acc = cv2.imread(str(baseline / "accumulation" / "000003.png"), cv2.IMREAD_UNCHANGED)
    assert np.allclose(acc / 255.0, out.accumulation, atol=0.5 / 255 + 1e-6)
    assert float(extra["accumulation"][3]) == pytest.approx(out.accumulation.mean(), abs=1e-5)


def test_resume_after_injected_failure(baseline, toy_field, field_poses, tmp_path, monkeypatch):
    _, field = toy_field
    out = tmp_path / "b" / "D4"
    real = rv.atomic_write_bytes
    calls = {"n": 0}

    def failing(path, data):
        calls["n"] += 1
        if calls["n"] == 11:  # image 4: depth written, accumulation not: a half-written frame
            raise KeyboardInterrupt("injected")
        return real(path, data)

    monkeypatch.setattr(rv, "atomic_write_bytes", failing)
    with pytest.raises(KeyboardInterrupt):
        main(RenderViewsConfig(width=W, height=H), out, RendererSpec("field", str(field)), poses_csv=field_poses,
             progress=False)
    monkeypatch.setattr(rv, "atomic_write_bytes", real)
    assert len(list((out / ".render_views" / "done").glob("*.json"))) == 3
    assert not (out / "dataset.json").exists()
    (out / "images" / ".000004.png.x.tmp").write_bytes(b"partial")       # a temp file of a killed write
    main(RenderViewsConfig(width=W, height=H), out, RendererSpec("field", str(field)), poses_csv=field_poses,
         progress=False)
    rep = json.loads((out / ".render_views" / "report.json").read_text())
    assert rep["resumed_from"] == 3 and rep["rendered_now"] == N - 3 and rep["partials_removed"] == 1
    assert tree(out) == tree(baseline)


def test_resume_after_sigkill(baseline, toy_field, field_poses, tmp_path):
    _, field = toy_field
    out = tmp_path / "c" / "D4"
    cmd = [sys.executable, "-m", "nvsaug.cli", "render-views", "--field", str(field), "--poses", str(field_poses),
           "--out", str(out), "--width", str(W), "--height", str(H)]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    from nvsaug.stage import staging_path
    from nvsaug.augment.render_views import run

    done = staging_path(out) / ".render_views" / "done"  # the command builds in its staging folder
    t0 = time.time()
    while time.time() - t0 < 300 and proc.poll() is None:  # the child starts torch first: slow on a loaded machine
        if done.is_dir() and len(list(done.glob("*.json"))) >= 2:
            break
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    n_done = len(list(done.glob("*.json")))
    assert 2 <= n_done < N, "the run was not killed mid-way"
    assert not out.exists()
    run(RenderViewsConfig(width=W, height=H), out, RendererSpec("field", str(field)), poses_csv=field_poses,
        progress=False)  # the command's stage function resumes from the staging folder
    assert json.loads((out / ".render_views" / "report.json").read_text())["resumed_from"] == n_done
    assert tree(out) == tree(baseline)


def test_rerun_with_other_arguments_refused(pillar, tmp_path):
    mesh, d1 = pillar
    spec, pg = RendererSpec("mesh", str(mesh)), PosegenConfig(depth_offsets=(0.5,))
    out = main(RenderViewsConfig(width=16, height=12), tmp_path / "D4", spec, source=d1, posegen=pg, progress=False)
    with pytest.raises(DatasetError, match="different arguments"):
        main(RenderViewsConfig(width=20, height=12), out, spec, source=d1, posegen=pg, progress=False)
    assert read_dataset(out).meta.camera.width == 16                    # untouched
    main(RenderViewsConfig(width=20, height=12, overwrite=True), out, spec, source=d1, posegen=pg, progress=False)
    assert read_dataset(out).meta.camera.width == 20
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x.txt").write_text("mine")
    with pytest.raises(DatasetError, match="not a render-views output"):
        main(RenderViewsConfig(width=16, height=12), tmp_path / "other", spec, source=d1, posegen=pg, progress=False)


def test_ray_local_actors_load_once(baseline, toy_field, field_poses, tmp_path):
    pytest.importorskip("ray")
    import ray

    _, field = toy_field
    out = tmp_path / "r" / "D4"
    tmp_ray = tempfile.mkdtemp(prefix="rv", dir="/tmp")  # short: Ray's socket paths must stay < 108 chars
    home_ray = Path.home() / ".ray"
    home_before = set(os.listdir(home_ray)) if home_ray.is_dir() else None
    os.environ["NVSAUG_RAY_TMPDIR"] = tmp_ray
    try:
        main(RenderViewsConfig(width=W, height=H, ray="local", workers=2, batch=2), out,
             RendererSpec("field", str(field)), poses_csv=field_poses, progress=False)
        assert not ray.is_initialized()                                  # it shut down what it started
    finally:
        if ray.is_initialized():
            ray.shutdown()
        os.environ.pop("NVSAUG_RAY_TMPDIR", None)
        shutil.rmtree(tmp_ray, ignore_errors=True)
        if home_ray.is_dir():  # remove what this test's Ray instance added under ~/.ray
            for n in set(os.listdir(home_ray)) - (home_before or set()):
                p = home_ray / n
                shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
            if home_before is None and not os.listdir(home_ray):
                home_ray.rmdir()
    rep = json.loads((out / ".render_views" / "report.json").read_text())
    assert len(rep["workers"]) == 2 and sum(rep["workers"].values()) == N
    assert all(v == 1 for v in rep["loads_per_worker"].values())          # each actor loaded the field once
    a, b = read_dataset(out), read_dataset(baseline)
    assert a.poses.images == b.poses.images
    for n in a.poses.images:
        ia, ib = a.load_image(n).astype(int), b.load_image(n).astype(int)
        assert np.abs(ia - ib).max() <= 1


def test_auto_workers_render_a_long_cpu_field_run_in_one_process_per_core(baseline, toy_field, field_poses, tmp_path,
                                                                           monkeypatch):
    """workers = 0: one single-threaded process per core for a field on the CPU once each has
    AUTO_VIEWS_PER_WORKER views, with the serial run's views; one process for short runs, meshes and GPUs."""
    from types import SimpleNamespace

    import torch

    spec = RendererSpec("field", "FIELD")
    cpu, gpu = SimpleNamespace(device=torch.device("cpu")), SimpleNamespace(device=torch.device("cuda"))
    per = rv.AUTO_VIEWS_PER_WORKER
    assert rv.auto_workers(spec, cpu, 4193, cpus=2) == 2
    assert rv.auto_workers(spec, cpu, 4193, cpus=64) == rv.AUTO_MAX_WORKERS
    assert rv.auto_workers(spec, cpu, 3 * per, cpus=16) == 3
    assert rv.auto_workers(spec, cpu, per - 1, cpus=2) == 1
    assert rv.auto_workers(spec, gpu, 4193, cpus=16) == 1
    assert rv.auto_workers(RendererSpec("mesh", "MESH"), cpu, 4193, cpus=16) == 1
    assert rv.auto_workers(cpu, cpu, 4193, cpus=16) == 1                  # a renderer object, not a recipe
    _, field = toy_field
    monkeypatch.setattr(rv, "AUTO_VIEWS_PER_WORKER", N // 2)
    monkeypatch.setattr(rv.os, "cpu_count", lambda: 2)                     # two cores, whatever runs the test
    pools = []
    run_processes = rv._run_processes
    monkeypatch.setattr(rv, "_run_processes", lambda *a: pools.append(a[4]) or run_processes(*a))
    out = tmp_path / "auto" / "D4"
    main(RenderViewsConfig(width=W, height=H), out, RendererSpec("field", str(field)), poses_csv=field_poses,
         progress=False)
    assert pools == [2]
    rep = json.loads((out / ".render_views" / "report.json").read_text())
    assert sum(rep["workers"].values()) == N and f":{os.getpid()}" not in "".join(rep["workers"])
    a, b = read_dataset(out), read_dataset(baseline)
    assert a.poses.images == b.poses.images
    for n in a.poses.images:
        assert np.abs(a.load_image(n).astype(int) - b.load_image(n).astype(int)).max() <= 1


def test_min_trust_drops_or_flags_low_trust_views(baseline, toy_field, field_poses, tmp_path):
    _, field = toy_field
    _, extra = read_poses_csv(baseline / "poses.csv", keep_extra=True)
    trust = np.array(extra["trust"], float)
    thr = float(np.median(trust)) + 1e-6
    n_low = int((trust < thr).sum())
    assert 0 < n_low < len(trust)
    drop = main(RenderViewsConfig(width=W, height=H, min_trust=thr), tmp_path / "drop", RendererSpec("field", str(field)),
                poses_csv=field_poses, progress=False)
    dd = read_dataset(drop)
    assert len(dd.poses) == len(trust) - n_low and dd.meta.provenance["counts"]["dropped_low_confidence"] == n_low
    _, ex = read_poses_csv(drop / "poses.csv", keep_extra=True)
    assert np.all(np.array(ex["trust"], float) >= thr)


def test_mesh_confidence_drop_and_flag_and_workers(pillar, tmp_path):
    mesh, d1 = pillar
    pg = PosegenConfig(standoff_offsets=(0.5, 3.0))
    spec = RendererSpec("mesh", str(mesh))
    full = main(RenderViewsConfig(width=32, height=24), tmp_path / "all", spec, source=d1, posegen=pg,
                progress=False)
    _, ex = read_poses_csv(full / "poses.csv", keep_extra=True)
    conf = np.array(ex["confidence"], float)
    # a mesh render is opaque where it hits: confidence = covered fraction, less from 5 m than from 2.5 m
    assert conf.max() > 0.9 and conf.min() < conf.max() - 0.05
    thr = float(np.median(conf))
    n_low = int(np.sum(conf < thr))
    drop = main(RenderViewsConfig(width=32, height=24, min_confidence=thr), tmp_path / "drop", spec, source=d1,
                posegen=pg, progress=False)
    dd = read_dataset(drop)
    assert len(dd.poses) == len(conf) - n_low and dd.meta.provenance["counts"]["dropped_low_confidence"] == n_low
    assert len(list((drop / "images").iterdir())) == len(dd.poses)
    flag = main(RenderViewsConfig(width=32, height=24, min_confidence=thr, low_confidence="flag", workers=2),
                tmp_path / "flag", spec, source=d1, posegen=pg, progress=False)
    _, fx = read_poses_csv(flag / "poses.csv", keep_extra=True)
    assert sum(int(v) for v in fx["low_confidence"]) == n_low
    rep = json.loads((flag / ".render_views" / "report.json").read_text())
    # which of the 2 spawned processes took the batches is up to the scheduler (a quiet machine may let one
    # process take them all); every image was rendered by exactly one of them
    assert 1 <= len(rep["workers"]) <= 2 and sum(rep["workers"].values()) == len(conf)
    for n in read_dataset(full).poses.images:                             # 2 processes = serial, bit for bit
        assert (flag / "images" / n).read_bytes() == (full / "images" / n).read_bytes()
    prov = read_dataset(full).meta.provenance
    assert prov["posegen"]["config"]["standoff_offsets"] == [0.5, 3.0]
    assert prov["source_dataset"] == str(d1) and prov["renderer"]["kind"] == "mesh"
    assert "source_image" in ex


def test_field_posegen_from_dataset(toy_field, tmp_path):
    ds, field = toy_field
    out = main(RenderViewsConfig(width=16, height=12), tmp_path / "D4", RendererSpec("field", str(field)),
               source=ds, posegen=PosegenConfig(depth_offsets=(0.2,), standoff_offsets=(0.3,), count=5,
                                                clearance=0.1), progress=False)
    d = read_dataset(out)
    c = d.meta.provenance["posegen"]["counts"]
    assert len(d.poses) == c["written"] <= 5
    assert c["candidates"] == 12 * 3 and d.meta.provenance["posegen"]["structure"]["kind"] == "points"


def test_cli_render_views(pillar, tmp_path):
    from typer.testing import CliRunner

    from nvsaug.cli import app

    mesh, d1 = pillar
    r = CliRunner().invoke(app, ["render-views", "--mesh", str(mesh), "--from", str(d1), "--out",
                                 str(tmp_path / "D4"), "--width", "16", "--height", "12",
                                 "--depth-offsets", "0.5", "--count", "4"])
    assert r.exit_code == 0, r.output
    assert "4 images" in r.output
    assert len(read_dataset(tmp_path / "D4").poses) == 4
    r = CliRunner().invoke(app, ["render-views", "--mesh", str(mesh), "--out", str(tmp_path / "x")])
    assert r.exit_code != 0 and "--from" in r.output


def test_posegen_main_with_field_depth(toy_field, tmp_path):
    from nvsaug.posegen.core import main as posegen_main

    ds, field = toy_field
    out = posegen_main(PosegenConfig(standoff_scales=(1.2,), clearance=0.1), ds, tmp_path / "p.csv", field=field)
    rep = json.loads(out.with_suffix(".json").read_text())
    assert rep["structure"]["kind"] == "points" and rep["structure"]["n_points"] > 100
    assert rep["counts"]["candidates"] == 12 and rep["source_standoff_median"] > 0.3
    poses, extra = read_poses_csv(out, keep_extra=True)
    assert len(poses) == rep["counts"]["written"]


def test_keep_renders_until_the_count_asked_passes(pillar, tmp_path):
    """``keep``: views rendered in a seeded random order until that many pass; a spent plan says so."""
    from nvsaug.augment.cli import render_summary

    mesh, d1 = pillar
    pg = PosegenConfig(depth_offsets=(0.5,), standoff_offsets=(0.5, 3.0))
    spec = RendererSpec("mesh", str(mesh))
    full = main(RenderViewsConfig(width=32, height=24), tmp_path / "all", spec, source=d1, posegen=pg, progress=False)
    poses, ex = read_poses_csv(full / "poses.csv", keep_extra=True)
    conf = dict(zip(poses.images, np.array(ex["confidence"], float)))
    thr = float(np.median(list(conf.values())))
    passing = {n for n, c in conf.items() if c >= thr}
    want = len(passing) // 2
    kw = dict(width=32, height=24, min_confidence=thr, keep=want, order_seed=3)
    got = main(RenderViewsConfig(**kw), tmp_path / "keep", spec, source=d1, posegen=pg, progress=False)
    d = read_dataset(got)
    c = d.meta.provenance["counts"]
    assert len(d.poses) == want == c["passed"] == c["wanted"] and set(d.poses.images) <= passing
    assert c["rendered"] < c["planned"] == len(conf)             # it stopped once enough passed
    assert sum(v["passed"] for v in c["by_depth_offset"].values()) == want
    # the same arguments give the same views (the order is seeded), and another seed draws others
    again = main(RenderViewsConfig(**kw), tmp_path / "keep2", spec, source=d1, posegen=pg, progress=False)
    assert read_dataset(again).poses.images == d.poses.images
    other = main(RenderViewsConfig(**{**kw, "order_seed": 4}), tmp_path / "keep3", spec, source=d1, posegen=pg,
                 progress=False)
    assert read_dataset(other).poses.images != d.poses.images
    # a plan too small for the count asked: everything is rendered, the passing ones kept, and the summary says so
    short = main(RenderViewsConfig(**{**kw, "keep": len(passing) + 3}), tmp_path / "short", spec, source=d1,
                 posegen=pg, progress=False)
    cs = read_dataset(short).meta.provenance["counts"]
    assert cs["written"] == cs["passed"] == len(passing) and cs["rendered"] == cs["planned"]
    line = render_summary(short, 0.0, thr)
    assert f"{len(passing)} of {len(passing) + 3} wanted passed" in line and "--max-planned" in line


def test_cli_max_planned_keeps_the_count(pillar, tmp_path):
    from typer.testing import CliRunner

    from nvsaug.cli import app

    mesh, d1 = pillar
    r = CliRunner().invoke(app, ["render-views", "--mesh", str(mesh), "--from", str(d1), "--out", str(tmp_path / "D4"),
                                 "--width", "16", "--height", "12", "--standoff-offsets", "0.5,3", "--count", "5",
                                 "--max-planned", "12", "--min-confidence", "0.5"])
    assert r.exit_code == 0, r.output
    assert "5 of 5 wanted passed" in r.output
    c = read_dataset(tmp_path / "D4").meta.provenance["counts"]
    assert c["planned"] <= 12 and c["written"] == 5 and c["rendered"] <= c["planned"]


def test_supersampled_render_is_the_block_mean_of_the_larger_render():
    """``supersample=2`` renders the camera scaled 2× and averages 2×2 blocks: a pixel-wide stripe pattern (which a
    one-ray render aliases) comes out as its mean grey; depth is the accumulation-weighted block mean."""
    from types import SimpleNamespace

    from nvsaug.augment.render_views import block_average, render_one
    from nvsaug.dataset import Camera
    from nvsaug.files import decode_image

    class Stripes:                       # a stripe per pixel column of the 2× render; depth 2 m / 4 m by row parity
        camera = Camera(32, 24, 30.0, 30.0, 15.5, 11.5)
        digest = "stripes"
        seen = []

        def render(self, T, cam, appearance=None):
            self.seen.append((cam.width, cam.height, cam.fx))
            u = np.arange(cam.width)[None, :].repeat(cam.height, 0)
            v = np.arange(cam.height)[:, None].repeat(cam.width, 1)
            rgb = np.repeat((u % 2 == 0)[..., None].astype(np.float32), 3, axis=2)
            acc = np.where(v % 2 == 0, 1.0, 0.5).astype(np.float32)
            return SimpleNamespace(rgb=rgb, depth=np.where(v % 2 == 0, 2.0, 4.0).astype(np.float32),
                                   accumulation=acc, depth_std=np.zeros_like(acc))

    r = Stripes()
    small = r.camera.scaled(16, 12)
    params = {"appearance": None, "depth_min_accumulation": 0.5, "spread_rel": 0.1, "supersample": 2}
    rec = render_one(r, (0, "v.png", np.eye(4).tolist()), small, params)
    assert r.seen[-1] == (32, 24, pytest.approx(30.0))      # rendered with the camera scaled 2×
    img = decode_image(rec["rgb"])
    assert img.shape == (12, 16, 3) and np.abs(img.astype(int) - 128).max() <= 1   # the stripes' mean, 0.5
    avg = block_average(r.render(np.eye(4), r.camera), 2, 12, 16)
    assert avg.depth == pytest.approx(np.full((12, 16), (2.0 * 1.0 + 4.0 * 0.5) / 1.5))
    assert avg.accumulation == pytest.approx(np.full((12, 16), 0.75))
    one = render_one(r, (0, "v.png", np.eye(4).tolist()), r.camera, {**params, "supersample": 1})
    assert set(np.unique(decode_image(one["rgb"]))) == {0, 255}  # one ray per pixel keeps the stripes
    with pytest.raises(Exception, match="supersample"):
        RenderViewsConfig(supersample=0)
