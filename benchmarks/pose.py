"""Pose-regressor generalization across depth (the paper's generalization table) + EKF fusion.

Synthetic basin runs at three mean depths (the paper's D1/D2/D3 analogue, world z):
D1 = −1.5 m, D2 = −3 m, D3 = −4 m (``nvsaug synth basin --depth``, different noise seeds), ingested at 5 Hz.
D4 = novel views rendered through a field trained on D1's reconstruction, the way ``nvsaug.demo`` does it:
``recon D1`` → ``train-field`` → ``render-views --from recon/dataset --points recon/points3D.ply
--depth-offsets … --standoff-offsets …`` (offsets positive = deeper / farther, i.e. toward D2/D3's depths).

Rows (all tested on D3 with the *true* camera poses of the synthetic run, gt_camera_poses.csv):
``D1`` · ``D1+D2`` · ``D1+D2+D4`` · ``D1+D2+D4+jitter``. Training labels are what ingest gives (USBL x/y,
altimeter z, compass orientation), as for a real run. Every row trains the same backbone (ResNet18, random
init, CNN head, d-loss, RGB) for the same number of gradient steps (epochs = steps·batch / N, rounded), with
no validation set (the model kept is the lowest-training-loss epoch) — D3 is never seen in training.
Columns: median L_p (m), median L_θ (deg), ``L = median L_p + d·median L_θ`` (eval-pose ``L_m``, d = 3 m)
and the training wall time. "+EKF" rows: ``nvsaug fuse`` of each model on D3 with compass + altimeter
(MC dropout, ``--time-baseline``): raw vs fused, and the per-frame time of fuse vs the plain prediction
(eval-pose) on the same decoded images (target < 1.5×).

Sizes (full run, chosen for ≈ 25 min on 2 shared CPU cores): 30 s runs (150 frames each at 5 Hz, 320×240),
field 3 min, D4 = 120 views, pose input 96×96 (not 224: CPU time), ≈ 150 steps of batch 16 per row, MC dropout
100 samples, torch on 1 thread (with another job on the second core, 2 threads were 3× slower). ``--quick``:
6 s runs at 160×120, 15 field iterations, 8 views, 64×64, 6 steps of 8, 10 MC samples (a smoke test only).

Every step is one ``nvsaug`` command; its outputs are cached under ``benchmarks/out/pose_cache[_quick]``
with a marker holding the exact arguments, so a rerun skips finished steps (changed arguments redo the step).
If ``train-field`` fails, D4 falls back to rendering the synthetic scene mesh (``render-views --mesh``,
an oracle renderer) and the table says so.

Prints the table and writes ``benchmarks/out/pose.json`` (``pose_quick.json`` with ``--quick``).
Run:  .venv/bin/python benchmarks/pose.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _steps import ROOT, add_config_options, apply_overrides, Runner, StepFailed, code_state, count, pick_metrics, read_json, truth_dataset  # noqa: E402

DEPTHS = {"D1": -1.5, "D2": -3.0, "D3": -4.0}
SEEDS = {"D1": 1, "D2": 2, "D3": 3}
ROWS = [("D1", ["D1"], False), ("D1+D2", ["D1", "D2"], False), ("D1+D2+D4", ["D1", "D2", "D4"], False),
        ("D1+D2+D4+jitter", ["D1", "D2", "D4"], True)]


@dataclass
class BenchConfig:
    """Sizes of one benchmark run (``full()`` ≈ 25 min on 2 shared cores, ``quick()`` a smoke test)."""

    seconds: float = 30.0            # synthetic run length per depth (10 Hz camera → 150 frames at 5 Hz)
    width: int = 320
    height: int = 240
    field_minutes: float | None = 3.0
    field_iters: int | None = None
    depth_offsets: str = "1,2"       # D4 depths: D1's −1.5 m → −2.5 / −3.5 m (toward D2/D3)
    standoff_offsets: str = "-0.5,0,0.5"
    views: int = 120                 # D4 size
    image_size: int = 96             # pose-regressor input (and D4 render) size: 96² fits the CPU budget
    backbone: str = "resnet18"
    arch: str = "cnn"
    batch_size: int = 16
    steps: int = 150                 # gradient steps per row (same for every row)
    lr: float = 1e-3
    d: float = 3.0                   # basin: mean camera-to-structure distance
    mc_samples: int = 100
    recon_max_image_size: int = 1600
    threads: int = 1                 # torch threads per step: on 2 shared cores 1 thread beat 2 (17 vs 5 img/s)
    seed: int = 0

    @staticmethod
    def full() -> "BenchConfig":
        return BenchConfig()

    @staticmethod
    def quick() -> "BenchConfig":
        return BenchConfig(seconds=6.0, width=160, height=120, field_minutes=None, field_iters=15, views=8,
                           image_size=64, batch_size=8, steps=6, mc_samples=10, recon_max_image_size=640)


def pipeline(conf: BenchConfig, cache: Path) -> dict:
    r = Runner(cache, conf.threads)
    th = ["--threads", conf.threads]
    res: dict = {"notes": []}
    # 1. three runs at three depths, ingested
    for k, z in DEPTHS.items():
        run = cache / f"run_{k}"
        r.run(f"synth_{k}", ["synth", "basin", "--out", run, "--seconds", conf.seconds, f"--depth={z}",
                             "--seed", SEEDS[k], "--width", conf.width, "--height", conf.height], [run])
        r.run(f"ingest_{k}", ["ingest", run, "--out", cache / k], [cache / k])
    d3t = truth_dataset(cache / "D3", cache / "run_D3", cache / "D3_truth")
    # 2. D4 from D1: recon → field → render-views (the demo's steps)
    recon, field, d4 = cache / "recon_D1", cache / "field_D1", cache / "D4"
    r.run("recon_D1", ["recon", cache / "D1", "--out", recon, "--max-image-size", conf.recon_max_image_size,
                       "--seed", conf.seed], [recon])
    budget = (["--minutes", conf.field_minutes] if conf.field_minutes else ["--iters", conf.field_iters])
    posegen = [f"--depth-offsets={conf.depth_offsets}", f"--standoff-offsets={conf.standoff_offsets}",
               "--count", conf.views, "--width", conf.image_size, "--height", conf.image_size, "--seed", conf.seed]
    d4_source = "field"
    try:
        r.run("train_field_D1", ["train-field", recon, "--out", field, *budget, "--seed", conf.seed, *th, "--quiet"],
              [field])
        res["field_eval"] = read_json(field / "eval.json")
        r.run("render_D4", ["render-views", "--field", field, "--from", recon / "dataset", "--points",
                            recon / "points3D.ply", *posegen, "--out", d4], [d4])
    except StepFailed as e:
        print(f"\n!! {e}\n!! D4 falls back to the synthetic scene mesh (render-views --mesh, an oracle)\n", flush=True)
        res["notes"].append(f"field path failed, D4 rendered from the scene mesh (oracle): {str(e).splitlines()[0]}")
        d4_source = "mesh (oracle; field failed)"
        d4 = cache / "D4_mesh"
        r.run("render_D4_mesh", ["render-views", "--mesh", cache / "run_D1" / "scene.ply", "--from", recon / "dataset",
                                 "--points", recon / "points3D.ply", *posegen, "--out", d4], [d4])
    res["d4_source"] = d4_source
    res["d4_report"] = read_json(d4 / ".render_views" / "report.json")
    sets = {"D1": cache / "D1", "D2": cache / "D2", "D4": d4}
    res["counts"] = {k: count(v) for k, v in {**sets, "D3_truth": d3t}.items()}
    # 3. train / eval / fuse per row
    rows = []
    for label, parts, jitter in ROWS:
        tag = label.replace("+", "_")
        n = sum(count(sets[p]) for p in parts)
        epochs = max(1, round(conf.steps * conf.batch_size / n))
        model, ev, fu = cache / "models" / tag, cache / "eval" / tag, cache / "fuse" / tag
        train = [a for p in parts for a in ("--train", sets[p])]
        r.run(f"train_{tag}", ["train-pose", *train, "--out", model, "--config", "custom", "--arch", conf.arch,
                               "--backbone", conf.backbone, "--loss", "d", "--d", conf.d, "--colour", "rgb",
                               "--image-size", conf.image_size, "--batch-size", conf.batch_size, "--epochs", epochs,
                               "--lr", conf.lr, "--patience", epochs + 1, "--seed", conf.seed,
                               "--jitter" if jitter else "--no-jitter", "--device", "cpu", *th], [model])
        r.run(f"eval_{tag}", ["eval-pose", model, d3t, "--out", ev, "--device", "cpu", *th], [ev])
        r.run(f"fuse_{tag}", ["fuse", model, d3t, "--out", fu, "--mc-samples", conf.mc_samples, "--time-baseline",
                              "--device", "cpu"], [fu])
        s = json.loads((model / "train_summary.json").read_text())
        m = json.loads((ev / "metrics.json").read_text())
        f = json.loads((fu / "metrics.json").read_text())
        tb = f["timing"].get("baseline", {})
        rows.append({
            "train": label, "n_train": n, "epochs": epochs, "steps": epochs * -(-n // conf.batch_size),
            "train_wall_s": s["wall_s"], "best_epoch": s["best_epoch"],
            "median_L_p_m": m["median_pos_err_m"], "median_L_theta_deg": m["median_ang_err_deg"], "L_m": m["L_m"],
            "eval_ms_per_image_batched": m.get("inference_ms_per_image_batched"),
            "eval_ms_per_image_batch1": m.get("inference_ms_per_image_batch1"),
            "ekf_raw": pick_metrics(f["raw"]), "ekf_fused": pick_metrics(f["fused"]),
            "ekf_gate": f["gate"], "ekf_sensors": f["sensors"], "ekf_frames_before_init": f["frames_before_init"],
            "mean_position_std_m": f["mean_position_std_m"], "mean_rotation_std_deg": f["mean_rotation_std_deg"],
            "timing": {"predict_plain_ms_per_image": 1e3 * tb.get("predict_plain_s_per_image", float("nan")),
                       "predict_mc_ms_per_image": 1e3 * tb.get("predict_mc_s_per_image", float("nan")),
                       "filter_ms_per_frame": 1e3 * f["timing"]["filter_s_per_frame"],
                       "fuse_ms_per_frame": 1e3 * tb.get("fuse_s_per_frame", float("nan")),
                       "fuse_over_eval_pose": tb.get("fuse_over_eval_pose"), "images": tb.get("images"),
                       "device": tb.get("device")},
            "fuse_notes": f.get("notes", []),
        })
    res["rows"] = rows
    res["steps"] = r.timings
    return res


def paper_comparison(rows: list[dict]) -> dict:
    """Relative cut of L: D4 (D1+D2 → D1+D2+D4; paper 30 %) and jitter (→ +jitter; paper a further 61.5 %)."""
    L = {r["train"]: r["L_m"] for r in rows}
    cut = lambda a, b: (L[a] - L[b]) / L[a] if L.get(a) else float("nan")  # noqa: E731
    return {"d4_cut": cut("D1+D2", "D1+D2+D4"), "jitter_further_cut": cut("D1+D2+D4", "D1+D2+D4+jitter"),
            "paper_d4_cut": 0.30, "paper_jitter_further_cut": 0.615}


def print_tables(conf: BenchConfig, res: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    c = res["counts"]
    fe = res.get("field_eval") or {}
    psnr = f", field held-out PSNR {fe['eval_psnr']:.1f} dB" if "eval_psnr" in fe else ""
    t = Table(title=f"pose generalization, test D3 (z −4 m, {c['D3_truth']} frames, true poses); "
                    f"{conf.backbone} {conf.arch} {conf.image_size}², d-loss d={conf.d:g} m, ≈{conf.steps} steps × "
                    f"batch {conf.batch_size}, {conf.threads} CPU thread(s); D4 = {c['D4']} views from "
                    f"{res['d4_source']}{psnr}")
    for col in ("trained on", "N", "epochs", "median L_p (m)", "median L_θ (°)", "L (m)", "train wall (s)"):
        t.add_column(col, justify="right" if col != "trained on" else "left")
    for r in res["rows"]:
        t.add_row(r["train"], str(r["n_train"]), str(r["epochs"]), f"{r['median_L_p_m']:.3f}",
                  f"{r['median_L_theta_deg']:.2f}", f"{r['L_m']:.3f}", f"{r['train_wall_s']:.0f}")
    for r in res["rows"]:
        f = r["ekf_fused"]
        t.add_row(f"{r['train']} +EKF", "", "", f"{f['median_L_p_m']:.3f}", f"{f['median_L_theta_deg']:.2f}",
                  f"{f['L_m']:.3f}", "")
    con = Console(width=150)
    con.print(t)
    t2 = Table(title=f"+EKF (compass 1°, altimeter 5 cm, MC dropout {conf.mc_samples} samples): raw (MC mean) vs "
                     f"fused on D3; per-frame time on the same decoded images, CPU {conf.threads} thread(s)")
    for col in ("model", "raw L (m)", "fused L (m)", "fused L_p (m)", "fused L_θ (°)", "gated pos/rot",
                "eval-pose ms/frame", "fuse ms/frame", "fuse / eval-pose"):
        t2.add_column(col, justify="right" if col != "model" else "left")
    for r in res["rows"]:
        g, tm = r["ekf_gate"], r["timing"]
        gate = f"{g['position']['rejected']}/{g['orientation']['rejected']}"
        t2.add_row(r["train"], f"{r['ekf_raw']['L_m']:.3f}", f"{r['ekf_fused']['L_m']:.3f}",
                   f"{r['ekf_fused']['median_L_p_m']:.3f}", f"{r['ekf_fused']['median_L_theta_deg']:.2f}", gate,
                   f"{tm['predict_plain_ms_per_image']:.2f}", f"{tm['fuse_ms_per_frame']:.2f}",
                   f"{tm['fuse_over_eval_pose']:.2f}×" if tm["fuse_over_eval_pose"] else "n/a")
    con.print(t2)
    pc = res["paper"]
    con.print(f"L cut by D4 (D1+D2 → D1+D2+D4): {100 * pc['d4_cut']:.1f} % (paper 30 %); "
              f"further cut by jitter: {100 * pc['jitter_further_cut']:.1f} % (paper 61.5 %)")
    for n in res["notes"]:
        con.print(f"note: {n}")


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="tiny runs / renders / training (smoke test)")
    p.add_argument("--cache", type=Path, default=None, help="default benchmarks/out/pose_cache[_quick]")
    p.add_argument("--fresh", action="store_true", help="delete the cache first")
    add_config_options(p, BenchConfig())
    a = p.parse_args(argv)
    conf = BenchConfig.quick() if a.quick else BenchConfig.full()
    apply_overrides(a, conf)
    out_dir = ROOT / "benchmarks" / "out"
    cache = a.cache or out_dir / ("pose_cache_quick" if a.quick else "pose_cache")
    if a.fresh and cache.exists():
        shutil.rmtree(cache)
    cache.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res = pipeline(conf, cache)
    res["paper"] = paper_comparison(res["rows"])
    res["config"] = asdict(conf)
    res["quick"] = a.quick
    res["wall_s_this_invocation"] = time.perf_counter() - t0
    res["wall_s_all_steps"] = sum(v["seconds"] for v in res["steps"].values())
    res["machine"] = f"{os.cpu_count()} CPU cores (shared), device cpu"
    res["code_state"] = code_state()
    from nvsaug.files import atomic_write_json

    path = atomic_write_json(out_dir / ("pose_quick.json" if a.quick else "pose.json"), res)
    print_tables(conf, res)
    print(f"steps total {res['wall_s_all_steps']:.0f} s (this invocation {res['wall_s_this_invocation']:.0f} s) → {path}")
    return res


if __name__ == "__main__":
    main()
