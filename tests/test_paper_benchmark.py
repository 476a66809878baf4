"""benchmarks/paper.py: seed aggregation, relative changes, the gap → jitter mapping, and one real model chain
(train-pose → eval-pose through the cached runner, in-process) whose record feeds a table."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import paper  # noqa: E402
from _steps import Runner  # noqa: E402


def test_mean_std_is_sample_std_over_finite_values():
    c = paper.mean_std([1.0, 2.0, 3.0, None, float("nan")])
    assert c == {"mean": 2.0, "std": pytest.approx(1.0), "n": 3}  # √(Σ(x − x̄)²/(n − 1)) = 1
    assert paper.mean_std([0.5]) == {"mean": 0.5, "std": 0.0, "n": 1}
    assert paper.mean_std([]) == {"mean": None, "std": None, "n": 0}


def test_relative_and_paired_change():
    assert paper.rel_change(0.20, 0.11) == pytest.approx(-0.45)  # the paper's +EKF step
    assert paper.PAPER["ekf"] == pytest.approx(-0.45)
    assert paper.rel_change(None, 1.0) is None and paper.rel_change(0.0, 1.0) is None
    p = paper.paired_change({0: 1.0, 1: 2.0, 2: 4.0}, {0: 0.5, 1: 2.0})  # seed 2 has no partner
    assert p["n"] == 2 and p["mean"] == pytest.approx(-0.25) and p["std"] == pytest.approx(np.std([-0.5, 0], ddof=1))


def general():
    conf = paper.PaperConfig(d4_policies="keep:0.5,aim:0.5")  # one extra policy row beside the default
    return paper.general_rows(conf), conf


def fake_recs(L: dict[str, list[float]], fused: dict[str, list[float]]) -> tuple[dict, dict]:
    """Records as run_model returns them, for the general table rows; ``L[row][seed]``."""
    recs, where = {}, {}
    rows, _ = general()
    for rw in rows:
        src = rw.base if rw.ekf else rw.label
        for s in range(3):
            name = f"{src}_s{s}"
            where[("general", rw.label, s)] = name
            if name in recs:
                continue
            v = L[src][s]
            recs[name] = {"L_m": v, "median_L_p_m": 0.8 * v, "median_L_theta_deg": 2.0, "mean_L_m": v,
                          "epochs_run": 10 + s, "best_epoch": 5, "final_train_loss": 0.1, "train_wall_s": 1.0,
                          "inference_ms_batch1": 3.0, "n_train": 100, "n_val": 20, "stopped_early": True,
                          "config": {"arch": "lstm", "backbone": "resnet18", "loss": "d", "colour": "rgb"}}
            if src in fused:
                recs[name]["ekf"] = {"raw": {"L_m": v}, "fused": {"L_m": fused[src][s], "median_L_p_m": 0.1,
                                                                   "median_L_theta_deg": 1.0}}
    return recs, where


def test_general_rows_follow_the_config():
    rows, conf = general()
    labels = [r.label for r in rows]
    assert labels == ["D1", "D1+D2", "D1+D2+EKF", "+D4 keep:0.5,aim:0.5", "+D4", "+D4+degrade", "+D4+degrade+EKF"]
    by = {r.label: r for r in rows}
    assert by["+D4 keep:0.5,aim:0.5"].parts == ("D1", "D2", "D4keep05aim05f12")
    # the degradation at training time (the default): D4's own renders, with the model fitted into D4degf12
    assert by["+D4+degrade"].parts == ("D1", "D2", "D4f12") and by["+D4+degrade"].degrade == "D4degf12"
    assert by["+D4"].parts == ("D1", "D2", "D4f12") and by["+D4"].degrade is None
    assert paper.model_name("general", "C6", ("D1", "D2", "D4f12"), "none", 0, "D4degf12") != paper.model_name(
        "general", "C6", ("D1", "D2", "D4f12"), "none", 0)
    copy = {r.label: r for r in paper.general_rows(paper.PaperConfig(degrade_mode="copy"))}
    assert copy["+D4+degrade"].parts == ("D1", "D2", "D4degf12") and copy["+D4+degrade"].degrade is None
    # the field of D1 + D2 (the paper's protocol); the default policy keeps the source rotation
    assert conf.d4_keys() == {"D4f12": "keep", "D4keep05aim05f12": "keep:0.5,aim:0.5"}
    one = paper.PaperConfig(field_runs="D1", d4_policies="keep")                 # one mapping run: the earlier names
    assert one.d4_keys() == {"D4": "keep", "D4keep": "keep"} and one.d4_default() == "D4"
    conf = paper.PaperConfig(d4_policies="keep;aim", orientation="keep:0.5,aim:0.5", degrade=False)
    labels = [r.label for r in paper.general_rows(conf)]
    assert labels == ["D1", "D1+D2", "D1+D2+EKF", "+D4 keep", "+D4 aim", "+D4", "+D4+EKF"]
    steps = paper.general_steps(paper.general_rows(conf))
    assert ("D1+D2", "+D4 aim", paper.PAPER["d4"]) in steps and ("+D4", "+D4+EKF", paper.PAPER["ekf"]) in steps
    # each table's steps from its own rows (the default run has the general and the sea table side by side)
    assert paper.steps_of_table("general", paper.general_rows(conf), conf) == steps
    assert paper.steps_of_table("sea", paper.SEA_ROWS, conf) == paper.SEA_STEPS
    jit = paper.PaperConfig(jitter_levels="none,measured")
    assert paper.steps_of_table("jitter", paper.jitter_rows(["none", "measured"]), jit) == (
        ("none", "measured", paper.PAPER["jitter"]),)
    # --oracle: the true views at D4's kept poses, compared with +D4 (not with the paper's −30 %)
    orc = paper.PaperConfig(oracle=True)
    by = {r.label: r for r in paper.general_rows(orc)}
    assert by["+D4 truth clean"].parts == ("D1", "D2", "D4truecleanf12")
    assert by["+D4 truth cam"].parts == ("D1", "D2", "D4truecamf12")
    steps = paper.general_steps(paper.general_rows(orc))
    assert ("+D4", "+D4 truth cam", None) in steps and ("+D4", "+D4 truth clean", None) in steps
    assert not [s for s in steps if s[0] == "D1+D2" and "truth" in s[1]]
    rl = {r.label: r for r in paper.general_rows(paper.PaperConfig(recon_labels=True))}
    assert rl["+D4 recon labels"].parts == ("D1rl", "D2rl", "D4f12")
    assert ("+D4", "+D4 recon labels", None) in paper.general_steps(tuple(rl.values()))
    # the kinds of run: their pitch, and the config / sea tables on the first kind only
    full = paper.PaperConfig(tables="config,general,sea")
    assert full.run_kinds() == ["aimed", "level"]
    a = paper.kind_config(full, "aimed", True, False)
    b = paper.kind_config(full, "level", False, False)
    assert a.pitch is None and a.tables == "config,general,sea" and b.pitch == 8.0 and b.tables == "general"


def test_table_aggregates_seeds_steps_and_detects_missing_cells():
    L = {"D1": [2.0, 2.2, 1.8], "D1+D2": [1.0, 1.2, 0.8], "+D4 keep:0.5,aim:0.5": [1.1, 1.3, 0.9], "+D4": [0.7, 0.8, 0.9],
         "+D4+degrade": [0.3, 0.3, 0.3]}
    fused = {"D1+D2": [0.9, 1.0, 1.1], "+D4+degrade": [0.2, 0.1, 0.15]}
    recs, where = fake_recs(L, fused)
    rows, _ = general()
    tab = paper.build_table("general", rows, where, recs, 3, paper.general_steps(rows))
    by = {r["label"]: r for r in tab["rows"]}
    assert by["D1"]["agg"]["L_m"]["mean"] == pytest.approx(2.0)
    assert by["D1"]["agg"]["L_m"]["std"] == pytest.approx(0.2)
    assert by["+D4+degrade+EKF"]["agg"]["L_m"]["mean"] == pytest.approx(0.15)   # EKF rows: the fused L
    assert by["+D4+degrade+EKF"]["agg"]["raw_L_m"]["mean"] == pytest.approx(0.3)
    steps = {(s["from"], s["to"]): s for s in tab["steps"]}
    d4 = steps[("D1+D2", "+D4")]
    assert d4["change"] == pytest.approx((0.8 - 1.0) / 1.0) and d4["paper"] == -0.30
    assert d4["paired"]["mean"] == pytest.approx(np.mean([-0.3, 0.8 / 1.2 - 1, 0.9 / 0.8 - 1]))
    assert steps[("D1+D2", "+D4 keep:0.5,aim:0.5")]["change"] == pytest.approx(0.1)
    assert steps[("+D4", "+D4+degrade")]["change"] == pytest.approx(0.3 / 0.8 - 1)
    assert steps[("+D4+degrade", "+D4+degrade+EKF")]["change"] == pytest.approx(-0.5)
    res = {"config": {"seeds": 3, "scale": 0.05, "paper_configs": False, "image_size": 96}, "tables": {"general": tab}}
    assert paper.missing_cells(res) == []
    h = paper.headline(res)
    assert "+D4 keep:0.5,aim:0.5 +10.0 % (higher on every seed)" in h and "+D4 -20.0 %" in h and "−30 %" in h
    del tab["rows"][4]["seeds"]["2"]  # a seed that did not finish is named
    assert paper.missing_cells(res) == ["general/+D4/seed 2"]
    # the printed tables render from this structure
    res.update(general_config="C6", gaps={}, jitter_ranges={}, data={"rendered": {}, "counts": {"D1": 5}}, notes=[])
    paper.print_tables(res)


def test_noise_estimate_and_gap_to_jitter(tmp_path):
    rng = np.random.default_rng(0)
    flat = np.full((96, 96), 120.0) + rng.normal(0, 5.0, (96, 96))
    from nvsaug.metrics import noise_sigma

    assert noise_sigma(flat) == pytest.approx(5.0, rel=0.1)
    ramp = np.tile(np.linspace(0, 200, 96), (96, 1))  # smooth structure is not noise
    assert noise_sigma(ramp) < 0.5
    base = rng.uniform(0.2, 0.8, (6, 48, 48, 3)).astype(np.float32)
    real = [paper.image_stats_row((255 * im).astype(np.uint8)) for im in base]
    darker = [paper.image_stats_row((255 * 0.8 * im).astype(np.uint8)) for im in base]
    col = lambda rows: {k: [r[k] for r in rows] for k in paper.STATS}  # noqa: E731
    g = paper.gap(col(real), col(darker))
    assert g["brightness"]["ratio"] == pytest.approx(0.8, abs=0.01)
    assert g["contrast"]["ratio"] == pytest.approx(0.8, abs=0.01)
    j = paper.jitter_from_gap([g])
    assert j["brightness"] == pytest.approx(0.2, abs=0.01) and j["contrast"] == pytest.approx(0.2, abs=0.01)
    assert paper.jitter_level("none", j) is None
    two = paper.jitter_level("2x", {"brightness": 0.1, "contrast": 0.2, "saturation": 0.3, "hue": 0.3})
    assert two == {"brightness": 0.2, "contrast": 0.4, "saturation": 0.6, "hue": 0.5}  # hue capped at 0.5
    assert paper.jitter_level("default", j) == paper.JITTER_DEFAULT


def test_model_chain_through_cached_runner_feeds_config_table(tmp_path):
    """A config-table cell from a real train-pose → eval-pose chain on a toy set with a 60/20/20 split."""
    from tests.toys.toydata import make_toy_dataset

    torch.set_num_threads(1)
    ds = make_toy_dataset(tmp_path / "D1_cfg", n=20, depth=1.5, width=48, height=36, seed=3)
    conf = paper.PaperConfig.quick()
    conf.image_size, conf.epochs, conf.seeds = 32, 2, 1
    data = {"sets": {"D1_cfg": ds}}
    m = paper.Model("cfg_C6_D1_cfg_none_s0", "C6", ("D1_cfg",), None, 0, f"{ds}:test", n_train=12, n_val=4)
    cache = tmp_path / "cache"
    r = Runner(cache, 1, inprocess=True)
    rec = paper.run_model(r, conf, data, m, cache)
    assert rec["n_train"] == 12 and rec["n_val"] == 4 and rec["n_test"] == 4
    assert rec["epochs_run"] == 2 and rec["final_train_loss"] > 0
    assert rec["config"]["backbone"] == "resnet18" and rec["config"]["arch"] == "lstm"  # CPU variant of C6
    m_json = json.loads((cache / "eval" / m.name / "metrics.json").read_text())
    assert rec["L_m"] == pytest.approx(m_json["median_pos_err_m"] + 3.0 * np.radians(m_json["median_ang_err_deg"]))
    assert rec["inference_ms_batch1"] > 0
    n_logs = len(list((cache / "logs").iterdir()))
    again = paper.run_model(r, conf, data, m, cache)  # cached: same record, nothing rerun
    assert again == rec and r.timings[f"train_{m.name}"]["cached"] and len(list((cache / "logs").iterdir())) == n_logs
    rows = paper.config_rows()[-1:]
    tab = paper.build_table("config", rows, {("config", "C6", 0): m.name}, {m.name: rec}, 1)
    cell = tab["rows"][0]["seeds"]["0"]
    assert cell["L_m"] == rec["L_m"] and tab["rows"][0]["agg"]["L_m"] == {"mean": rec["L_m"], "std": 0.0, "n": 1}


def test_run_models_pool_records_failures_and_keeps_going(monkeypatch, tmp_path):
    """--jobs 2: every model runs (costliest first), a failed step is recorded and the others finish."""
    from _steps import StepFailed

    seen = []

    def fake(r, conf, data, m, cache):
        seen.append(m.name)
        if m.name == "bad":
            raise StepFailed("step train_bad failed (exit 2)")
        return {"L_m": float(m.n_train)}
    monkeypatch.setattr(paper, "run_model", fake)
    conf = paper.PaperConfig(jobs=2)
    models = {n: paper.Model(n, "C6", ("D1",), None, 0, "x", n_train=k) for n, k in (("a", 10), ("bad", 30), ("c", 20))}
    recs, failed = paper.run_models(Runner(tmp_path, 1), conf, {}, models, tmp_path)
    assert recs == {"a": {"L_m": 10.0}, "c": {"L_m": 20.0}} and list(failed) == ["bad"]
    conf.jobs = 1
    seen.clear()
    paper.run_models(Runner(tmp_path, 1), conf, {}, models, tmp_path)
    assert seen == ["bad", "c", "a"]  # the costliest first
    models["late"] = paper.Model("late", "C6", ("D1",), None, 1, "x", n_train=99)
    seen.clear()
    paper.run_models(Runner(tmp_path, 1), conf, {}, models, tmp_path)
    assert seen == ["bad", "c", "a", "late"]  # seed by seed: a run cut short has whole seeds


def test_config_findings_say_which_hold():
    L = {"C1": [2.0, 2.0, 2.0], "C2": [1.0, 1.0, 1.0], "C3": [0.8, 0.9, 1.1], "C4": [0.7, 0.7, 0.7],
         "C5": [0.9, 1.0, 1.2], "C6": [0.5, 0.6, 0.8]}
    rows = paper.config_rows()
    recs, where = {}, {}
    for rw in rows:
        for s in range(3):
            name = f"{rw.label}_s{s}"
            where[("config", rw.label, s)] = name
            recs[name] = {"L_m": L[rw.label][s], "median_L_p_m": 0.1, "median_L_theta_deg": 1.0}
    tab = paper.build_table("config", rows, where, recs, 3)
    lines = paper.config_findings({"tables": {"config": tab}})
    assert len(lines) == 4
    assert lines[0].startswith("the d-loss beats the β-loss: holds here on every seed")
    # C3 (0.8, 0.9, 1.1) against C2 (1.0 each): lower on the mean, not on seed 2
    assert lines[1].startswith("colour beats grayscale: holds here on the mean, not on every seed")
    assert lines[2].startswith("ResNet50 beats GoogLeNet: holds here on every seed")
    # C5 against C3: higher on every seed; C6 against C4: lower on two seeds, higher on one
    assert lines[3].startswith("CNN+LSTM beats CNN: holds here in part")


def test_convergence_note_names_models_whose_best_epoch_is_in_the_last_three():
    res = {"config": {"epochs": 40}, "models": {"a": {"best_epoch": 36}, "b": {"best_epoch": 37},
                                                "c": {"best_epoch": 12}}}
    assert paper.convergence_note(res).startswith("2 of 3 models converged") and paper.convergence_note(res).endswith(
        "not: b")


def test_collect_only_reads_finished_models_and_trains_nothing(tmp_path):
    cache = tmp_path
    done = paper.Model("gen_done_s0", "C6", ("D1",), None, 0, "x")
    todo = paper.Model("gen_todo_s0", "C6", ("D1",), None, 0, "x")
    (cache / "models" / done.name).mkdir(parents=True)
    (cache / "eval" / done.name).mkdir(parents=True)
    (cache / "models" / done.name / "train_summary.json").write_text(json.dumps({
        "epochs_run": 9, "best_epoch": 4, "stopped_early": True, "final_train_loss": 0.2, "best_val_loss": 0.3,
        "wall_s": 5.0, "data": {"n_train": 10, "n_val": 2},
        "config": {k: "x" for k in ("name", "arch", "backbone", "colour", "loss", "image_size", "jitter",
                                    "jitter_brightness", "jitter_contrast", "jitter_saturation", "jitter_hue")}}))
    (cache / "eval" / done.name / "metrics.json").write_text(json.dumps({
        "L_m": 1.5, "median_pos_err_m": 1.0, "median_ang_err_deg": 9.5, "mean_L_m": 1.7, "n_images": 7}))
    conf = paper.PaperConfig(collect_only=True)
    recs, failed = paper.run_models(Runner(cache, 1), conf, {}, {m.name: m for m in (done, todo)}, cache)
    assert recs[done.name]["L_m"] == 1.5 and recs[done.name]["best_epoch"] == 4
    assert list(failed) == [todo.name] and not (cache / "models" / todo.name).exists()
