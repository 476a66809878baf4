"""The paper's tables on synthetic runs with exact truth: seeded, trained to convergence, beside the paper.

**Kinds of run** (``--runs``, default both): ``aimed`` (synth aims the camera at the structure: it looks 36° down
at D1's −1.5 m and 8° at D2 / D3) and ``level`` (the pitch held at ``--level-pitch`` 8° at every depth, an ROV
flying level). Each kind is a full set of runs, fields, renders and models in ``CACHE/<kind>/`` and its own
``<name>_<kind>.json``; the config and sea tables run on the first kind only. A survey team does not know how
the next run will be flown, so the D4 policy is judged on both.

**Data** (the paper's design at one stated scale ``--scale s``). Basin runs (``nvsaug synth basin``, 320×240,
10 Hz camera) at mean depths D1 −1.5 m, D2 −3 m, D3 −4 m with different noise seeds, ingested at ``rate`` (5 Hz),
each run ``N_k/rate`` seconds long for ``N_k = round(s·P_k)`` frames with the paper's sizes
``P = {D1 2165, D2 2956, D3 933, D4 4193}`` (the sizes are run lengths: every run starts on the same lawnmower
path, 12 s per lane, so the shorter D3 flies the start of what D1 and D2 flew, at its own depth); training labels
are ingest's (USBL x/y, altimeter z, compass), as for a real run. D4: ``recon`` of ``--field-runs`` (default D1 + D2, merged: the paper's protocol) → ``train-field`` →
``render-views`` at posegen depth offsets (positive = deeper, toward D2/D3) and standoff offsets, rendered at the
pose regressor's input size, with the orientation policy ``--orientation`` (default: posegen's, ``keep``, the
paper's rule); ``--d4-policies`` (default none; e.g. ``keep:0.5,aim:0.5``) renders one more set per policy (``D4keep05aim05``,
…) from the same field. ``⌈o·N_4⌉`` poses are rendered (oversampling ``o``) and each set keeps ``N_4``
of the views whose ``trust`` column is ``≥ --min-trust``; a shortfall is reported. ``D4deg`` is D4 through
``nvsaug degrade --match D12`` (blur, noise, JPEG and colour of the frames of D1 + D2 at the input size); the
"+D4+degrade" row trains on D4 with that model applied afresh each epoch (``train-pose --degrade-model``: half of the
renders, each at a random strength; ``--degrade-mode copy`` trains on the degraded copy instead). The
sea variant (``synth --turbidity sea``, recon ``--enhance clahe``) is the paper's D5 / D6 / D7 analogue: D5
(train, −1.5 m, size of D1), D6 (test, −4 m, size of D3), D7 (rendered from D5 with ``--orientation``, size of D4)
— those sizes are our choice, the paper's D5–D7 sizes are not used here.

**Splits.** Every training set is split at random (seed 0) into train / val = ``1 − v`` / ``v`` (``v = 0.15``);
validation (early stopping) pools the val rows of all training sets of a row, never a test frame. The
configuration table uses D1 with the paper's 60 / 20 / 20 split (train / val / *test*). Test sets carry the
run's true camera poses (``gt_camera_poses.csv``), so every error is against the truth.

**Training.** ``nvsaug train-pose`` (batch 16, random init, no pretrained weights) with each config's optimizer
(the paper's protocol: SGD for C1–C3 at ``lr_sgd`` 1e-2, Adam for C4–C6 at ``lr`` 1e-3; no grid search here, a
stated deviation), the lr times 0.3 after 2 epochs without a new best pooled val loss (``--lr-drop``), early
stopping after ``patience`` (5) such epochs, at most ``epochs`` (60); the model kept is the best-val epoch.
Every row reports the epochs run, the best epoch, whether it stopped early and the final training loss. CPU
configs (default) keep each config's architecture, loss and colour and change only the backbone and the input
size: GoogLeNet stays (C1, C2, C3, C5), ResNet50 becomes ``--backbone`` (ResNet18; C4, C6), at ``image_size``² (96);
``--paper-configs`` runs C1–C6 exactly (GoogLeNet / ResNet50, 224²). The generalization and sea tables use
``--general-config`` (C6, or ``best``: the lowest mean L of the config table).

**General table rows:** D1, D1+D2, D1+D2+EKF, one ``+D4 <policy>`` row per ``--d4-policies``, +D4 (the default
policy, keep: the paper's method), +D4+degrade, and the EKF on the last. ``--oracle`` adds two bounds: "+D4 truth
clean" (D4's kept poses and labels with the true scene's noise-free views at the render size: a perfect field) and
"+D4 truth cam" (the frames the runs' camera would record there, 320×240 with its noise, drift and JPEG: a perfect
field with the render-vs-real gap closed), each against +D4; ``--recon-labels`` adds "+D4 recon labels" (D1 and D2
labelled by D4's recon: SfM poses aligned to the track, instead of ingest's). Models are trained seed by seed, so a
run cut short has whole seeds.

**Metrics** (docs/conventions.md): per test frame ``L_p = ‖p − p̂‖₂`` and the exact angle ``θ``; a cell is
``L = median L_p + d·median θ`` (θ in rad, d = 3 m, eval-pose's ``L_m``), ``L_p`` = median L_p, ``L_θ`` = median θ
(deg). Over the ``n`` seeds a cell is ``mean ± std`` with the sample std ``√(Σ(x − x̄)²/(n − 1))``. The relative
change of a step a → b is ``Δ = (L̄_b − L̄_a)/L̄_a`` (of the seed means), printed beside the per-seed paired change
``mean_s((L_b,s − L_a,s)/L_a,s) ± std`` and the paper's (+D4 −30 %, +jitter −61.5 %, +EKF 0.20 → 0.11 m = −45 %).
"+EKF" rows: ``nvsaug fuse`` of the row's model on the test run with compass + altimeter (MC dropout).

**Render-vs-real gap.** Measured on the images as the network sees them (``image_size``², area resampling) with
:func:`nvsaug.metrics.image_stats` plus mean chroma and noise (:func:`nvsaug.metrics.noise_sigma`), each
D4 set against D1 and D2 (D7 against D5). ``--jitter-levels`` (default none) adds a table of D1+D2+D4 with
torchvision ColorJitter ranges from the gap (:func:`jitter_from_gap`): ``none`` / ``measured`` / ``2x`` /
``default`` (0.4, 0.4, 0.4, 0.1).

**Outputs.** Prints the tables, writes ``benchmarks/out/<name>_<kind>.json`` (and ``<name>.json`` over the kinds)
and the plots in ``benchmarks/out/<name>_<kind>_plots/``: CDFs of position and angle error per row and table, and
the D3 trajectory (truth, raw, +EKF). Each step is one ``nvsaug`` command cached under
``benchmarks/out/<name>_cache/<kind>`` (``benchmarks/_steps.py``): a rerun skips finished steps, changed
arguments redo them. ``--jobs 2`` runs two training chains at once (one torch thread each).

**Budget.** Default: scale 0.04 (D1 87, D2 118, D3 37, D4 168 of 336 rendered; D5 87, D6 37, D7 168), 3 seeds.
Measured times are in docs/results.md.
``--quick``: scale 0.01, 2 seeds, 64², 3 epochs, 160×120 runs, 15 field steps, in-process, the aimed kind only
(the 160×120 runs may not register; their D4 / D7 then come from the scene mesh and the table says so).

Run:  ``.venv/bin/python benchmarks/paper.py [--quick] [--runs aimed,level] [--tables config,general,sea]``
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import shutil
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from nvsaug.posegen.orientation import DEFAULT_ORIENTATION, policy_tag  # noqa: E402
from nvsaug.render.config import preset as field_preset  # noqa: E402
from nvsaug.render.trust import TrustConfig  # noqa: E402
from _steps import (ROOT, add_config_options, apply_overrides, Runner, StepFailed, code_state, count, dataset_digest, file_digest,  # noqa: E402
                    linked_dataset, pick_metrics, read_json)

#: the paper's dataset sizes (frames)
PAPER_SIZES = {"D1": 2165, "D2": 2956, "D3": 933, "D4": 4193}
#: sea analogue sizes: our choice (D5 like D1, D6 like D3, D7 like D4)
SEA_SIZES = {"D5": PAPER_SIZES["D1"], "D6": PAPER_SIZES["D3"], "D7": PAPER_SIZES["D4"]}
RUNS = {  # real (camera) runs: depth (world z), noise seed, turbidity
    "D1": (-1.5, 1, "clear"), "D2": (-3.0, 2, "clear"), "D3": (-4.0, 3, "clear"),
    "D5": (-1.5, 5, "sea"), "D6": (-4.0, 6, "sea"),
}
RENDERED = {"D4": "D1", "D7": "D5"}  # rendered set → the run its field is trained on
#: the general table's rendered variants: D4 (the default policy), D4keep / D4aim / D4perturb (one policy each)
#: and D4deg (D4 through the degradation model fitted to D1); each is rendered from D1's field
D4_VARIANT_PREFIX = "D4"
KINDS = ("aimed", "level")  # the runs' attitude: the camera aimed at the structure, or its pitch held
#: the paper's reported relative changes of L; None: not known here
PAPER = {"d4": -0.30, "jitter": -0.615, "ekf_from_m": 0.20, "ekf_to_m": 0.11, "ekf": (0.11 - 0.20) / 0.20}
CONFIGS = ("C1", "C2", "C3", "C4", "C5", "C6")
TABLES = ("config", "general", "sea")
JITTER_DEFAULT = {"brightness": 0.4, "contrast": 0.4, "saturation": 0.4, "hue": 0.1}
STATS = ("brightness", "contrast", "chroma", "cast_a", "cast_b", "sharpness", "noise")


@dataclass
class PaperConfig:
    """Sizes and settings of one run (``full()``: the default, ``quick()``: a smoke test)."""

    scale: float = 0.04              # every dataset = round(scale · paper size): D1 87, D2 118, D3 37, D4 168
    seeds: int = 3                   # training seeds per row (init + batch order); data and D4 are fixed
    tables: str = "config,general,sea"
    rate: float = 5.0                # frames kept per second by ingest; run length = N / rate
    fps: float = 10.0
    width: int = 320
    height: int = 240
    recon_max_image_size: int = 1600
    recon_prior_ba: bool = True      # recon's prior-weighted bundle adjustment (off: --no-prior-ba)
    # recon's threads (0: all cores). No setting makes recon repeatable between processes: on one thread, too,
    # COLMAP's SIFT gave other keypoints on 3 of 87 identical frames, and the models and fields that follow differ
    recon_threads: int = 0
    field_minutes: float | None = None  # a wall-time budget (--field-minutes) gives fewer steps on a loaded machine
    field_iters: int | None = 720    # steps of train-field (≈ 4 min on 2 idle cores): the same field under any load
    depth_offsets: str = "1,2"       # each source frame (D1, D2) 1 / 2 m deeper: D2 + 1 m reaches D3 (−4 m)
    standoff_offsets: str = "-0.5,0,0.5"
    orientation: str = DEFAULT_ORIENTATION  # posegen policy of D4 / D7 (the "+D4" row)
    d4_policies: str = ""            # more D4 rows, one per policy, ";"-separated (e.g. "keep:0.5,aim:0.5;aim")
    # the runs D4's field (recon → train-field) and its source poses come from: the paper trains its NVS model on
    # images of D1 and D2, so D4's poses 1–2 m deeper than D2's reach D3's depth; "D1": one mapping run alone
    field_runs: str = "D1,D2"
    degrade: bool = True             # the "+D4+degrade" row: D4 through `nvsaug degrade --match <degrade_match>`
    # the real frames the degradation is fitted to: D1, D2, or D12 (D1 + D2 merged, the frames D4's field learnt from)
    degrade_match: str = "D12"
    # how the row uses the fitted model: "train" (train-pose --degrade-model: D4's renders degraded afresh each
    # epoch, half of them, at a random strength) or "copy" (D4 replaced by the degraded copy that degrade writes)
    degrade_mode: str = "train"
    degrade_prob: float = 0.5        # train mode: the share of D4's renders degraded in each epoch
    # the "+D4 truth" rows: D4's kept poses seen by the true scene instead of the field — noise-free at the render
    # size (clean: a perfect field), and as the runs' camera records them (camera: the render gap closed). They bound
    # what any better field or degradation model could give
    oracle: bool = False
    # the "+D4 recon labels" row: D1 and D2 labelled with the poses of D4's recon (SfM aligned to the track, as
    # recon's dataset/ holds them) instead of ingest's USBL / altimeter / compass labels; D4 and the splits unchanged
    recon_labels: bool = False
    min_trust: float = 0.5           # D4 keeps renders with trust ≥ this (README: 0.5 keeps the ≥ 20 dB views)
    trust_oversample: float = 2.0    # poses rendered per D4 view kept (when min_trust > 0)
    supersample: int = 1             # render-views --supersample of D4 / D7 (s×s rays per pixel, averaged)
    image_size: int = 96
    backbone: str = "resnet18"       # CPU backbone of C2–C6 (C1 keeps GoogLeNet)
    paper_configs: bool = False      # C1–C6 exactly (GoogLeNet / ResNet50, LSTM) at 224²
    general_config: str = "C6"       # config of the generalization / sea tables, or "best"
    batch_size: int = 16
    epochs: int = 60                 # cap; early stopping ends most rows before (a cap of 40 stopped 2 models with their best among the last 3)
    patience: int = 5                # early stopping: epochs without a new best pooled val loss
    lr: float = 1e-3                 # Adam configs (C4–C6)
    lr_sgd: float = 1e-2             # SGD configs (C1–C3, the paper's protocol)
    lr_drop: float = 0.3             # plateau schedule: lr × 0.3 after lr_drop_patience epochs without a new best
    lr_drop_patience: int = 2
    val_fraction: float = 0.15
    d: float = 3.0                   # basin: mean camera-to-structure distance (m)
    mc_samples: int = 50             # MC-dropout samples of fuse
    gate_prob: float = 0.999         # fuse's χ² gate (1 disables it)
    jitter_levels: str = ""          # a jitter table of D1+D2+D4 at these levels (none,measured,2x,default)
    jobs: int = 2                    # training chains at once (subprocesses, one torch thread each)
    collect_only: bool = False       # train nothing: tables from the models already in the cache (a cut-short run)
    inprocess: bool = False          # run the nvsaug commands in this interpreter (no start-up per step)
    device: str = "cpu"              # train-pose / eval-pose / fuse / render-views device (cuda for --paper-configs)
    threads: int = 1                 # torch threads of each pose-training / eval step
    field_threads: int = 2           # train-field runs alone in the data phase: both cores
    seed: int = 0                    # seed of data-side steps (recon, field, posegen, splits)
    # the kinds of run, each a full set of runs and tables in its own cache folder: "aimed" (synth aims the camera at
    # the structure: it looks 36° down at D1's −1.5 m and 8° at D2 / D3) and "level" (the pitch held at
    # level_pitch at every depth, an ROV flying level). The config and sea tables run on the first kind only
    runs: str = "aimed,level"
    level_pitch: float = 8.0
    pitch: float | None = None       # synth --pitch of the runs: set per kind (aimed None, level level_pitch)

    @staticmethod
    def full() -> "PaperConfig":
        return PaperConfig()

    @staticmethod
    def quick() -> "PaperConfig":
        return PaperConfig(scale=0.01, seeds=2, width=160, height=120,
                           recon_max_image_size=640, field_minutes=None, field_iters=15, field_threads=1,
                           min_trust=0.0, image_size=64, runs="aimed",
                           batch_size=8, epochs=3, patience=1, lr_drop_patience=1, mc_samples=10, jobs=1,
                           inprocess=True)

    def table_list(self) -> list[str]:
        t = [x.strip() for x in self.tables.split(",") if x.strip()]
        bad = [x for x in t if x not in TABLES]
        if bad:
            raise SystemExit(f"--tables: unknown {bad}; choose from {','.join(TABLES)}")
        return t

    def run_kinds(self) -> list[str]:
        k = [x.strip() for x in self.runs.split(",") if x.strip()]
        bad = [x for x in k if x not in KINDS]
        if bad or not k:
            raise SystemExit(f"--runs: unknown {bad or k}; choose from {','.join(KINDS)}")
        return k

    def field_run_list(self) -> list[str]:
        runs = [x.strip() for x in self.field_runs.split(",") if x.strip()]
        if not runs or any(x not in ("D1", "D2") for x in runs):
            raise SystemExit(f"--field-runs: D1 and/or D2, got {self.field_runs!r}")
        return runs

    def d4_tag(self) -> str:
        """'' for a field of D1 alone (the names of earlier runs), else ``f12``-style (D4f12, D4keepf12, …)."""
        runs = self.field_run_list()
        return "" if runs == ["D1"] else "f" + "".join(x[1:] for x in runs)

    def d4_default(self) -> str:
        return f"D4{self.d4_tag()}"

    def d4_keys(self) -> dict[str, str]:
        """The rendered general-table sets: ``{key: policy}`` (D4: the default, then one per extra policy)."""
        t = self.d4_tag()
        out = {f"D4{t}": self.orientation}
        for pol in (x.strip() for x in self.d4_policies.split(";") if x.strip()):  # ";": a mixture has commas
            out[f"D4{policy_tag(pol)}{t}"] = pol
        return out

    def jitter_list(self) -> list[str]:
        lv = [x.strip() for x in self.jitter_levels.split(",") if x.strip()]
        bad = [x for x in lv if x not in ("none", "measured", "2x", "default")]
        if bad:
            raise SystemExit(f"--jitter-levels: unknown {bad}; choose from none,measured,2x,default")
        return lv


def sizes(scale: float) -> dict[str, int]:
    """``N_k = max(4, round(scale · P_k))`` for D1–D7 (P: the paper's sizes, sea analogue of module doc)."""
    return {k: max(4, int(round(scale * v))) for k, v in {**PAPER_SIZES, **SEA_SIZES}.items()}


# ----------------------------------------------------------------------------------------------------------
# statistics: mean ± std over seeds, relative change of a step
# ----------------------------------------------------------------------------------------------------------

def mean_std(values) -> dict:
    """``{"mean": x̄, "std": s, "n": n}`` over the finite values, ``s = √(Σ(x − x̄)²/(n − 1))`` (0 for n = 1)."""
    v = np.asarray([x for x in values if x is not None], dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0, "n": int(v.size)}


def rel_change(a: float | None, b: float | None) -> float | None:
    """``Δ = (b − a)/a`` (negative = b is better); None when undefined."""
    if a is None or b is None or not np.isfinite(a) or not np.isfinite(b) or a == 0:
        return None
    return float((b - a) / a)


def paired_change(a: dict[int, float], b: dict[int, float]) -> dict:
    """Per-seed ``(b_s − a_s)/a_s`` over the seeds both have, as :func:`mean_std` plus the list (``per_seed``)."""
    per = [rel_change(a[s], b[s]) for s in sorted(set(a) & set(b))]
    return {**mean_std(per), "per_seed": [x for x in per if x is not None]}


def fmt_ms(c: dict | None, digits: int = 3) -> str:
    if not c or c.get("mean") is None:
        return "—"
    return f"{c['mean']:.{digits}f} ± {c['std']:.{digits}f}" + (f" (n={c['n']})" if c["n"] < 2 else "")


def fmt_pct(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:+.1f} %"


# ----------------------------------------------------------------------------------------------------------
# image statistics → jitter ranges
# ----------------------------------------------------------------------------------------------------------

def image_stats_row(img: np.ndarray) -> dict[str, float]:
    """:data:`STATS` of one image as the network sees it (:func:`nvsaug.augment.degrade.image_stats`: QA's
    brightness, contrast, cast, sharpness, plus mean chroma, what ColorJitter's saturation scales, and noise)."""
    from nvsaug.augment.degrade import image_stats

    s = image_stats(img, img)
    return {k: s[k] for k in STATS}


def set_stats(ds_dir: Path, size: int, max_images: int = 200) -> dict[str, list[float]]:
    """Per-image :func:`image_stats_row` of up to ``max_images`` evenly spaced images of a dataset, each
    resampled to ``size``² as the pose regressor sees it (``nvsaug.trainers.data.load_images``)."""
    from nvsaug.dataset import read_dataset
    from nvsaug.trainers.data import load_images

    ds = read_dataset(ds_dir)
    names = list(ds.poses.images)
    pick = np.unique(np.linspace(0, len(names) - 1, min(max_images, len(names))).round().astype(int))
    imgs = load_images([ds.image_path(names[i]) for i in pick], size)
    rows = [image_stats_row(im) for im in imgs]
    return {k: [r[k] for r in rows] for k in STATS}


def gap(real: dict[str, list[float]], gen: dict[str, list[float]]) -> dict:
    """Generated vs real: per statistic the means and the ratio ``gen/real``; the hue angle of the mean colour
    cast ``h = atan2(b*, a*)`` of each and their difference (deg)."""
    out = {}
    for k in STATS:
        r, g = float(np.mean(real[k])), float(np.mean(gen[k]))
        out[k] = {"real_mean": r, "generated_mean": g, "real_std": float(np.std(real[k])),
                  "generated_std": float(np.std(gen[k])), "ratio": g / r if r else None, "diff": g - r}
    hr = math.degrees(math.atan2(out["cast_b"]["real_mean"], out["cast_a"]["real_mean"]))
    hg = math.degrees(math.atan2(out["cast_b"]["generated_mean"], out["cast_a"]["generated_mean"]))
    out["hue_deg"] = {"real": hr, "generated": hg, "diff": (hg - hr + 180.0) % 360.0 - 180.0,
                      "cast_real": math.hypot(out["cast_a"]["real_mean"], out["cast_b"]["real_mean"]),
                      "cast_generated": math.hypot(out["cast_a"]["generated_mean"], out["cast_b"]["generated_mean"])}
    return out


def jitter_from_gap(gaps: list[dict], min_cast: float = 1.0, max_factor: float = 1.0) -> dict[str, float]:
    """ColorJitter ranges that cover the measured gap(s) (the largest over the real references).

    torchvision draws a brightness factor ``b ∈ [1 − a_b, 1 + a_b]`` (multiplies the image), a contrast factor
    ``c`` (scales ``std(Y)`` about the mean grey), a saturation factor (scales chroma) and a hue shift in
    ``[−a_h, a_h]`` turns of the hue circle, so ``a_b = |B_g/B_r − 1|``, ``a_c = |C_g/C_r − 1|``,
    ``a_s = |χ_g/χ_r − 1|`` (χ mean chroma) and ``a_h = |Δh|/360°`` (Δh: hue angle of the mean cast; 0 when a
    cast is below ``min_cast`` Lab units, where its angle means nothing), ``a_h ≤ 0.5``; the factor ranges are
    capped at ``max_factor`` (1: factors in [0, 2]; a larger gap is beyond what jitter should cover)."""
    def ratio_gap(g: dict, k: str) -> float:
        r = g[k]["ratio"]
        return min(max_factor, abs(r - 1.0)) if r is not None and np.isfinite(r) else 0.0

    def hue_gap(g: dict) -> float:
        h = g["hue_deg"]
        if min(h["cast_real"], h["cast_generated"]) < min_cast:
            return 0.0
        return min(0.5, abs(h["diff"]) / 360.0)
    return {"brightness": max(ratio_gap(g, "brightness") for g in gaps),
            "contrast": max(ratio_gap(g, "contrast") for g in gaps),
            "saturation": max(ratio_gap(g, "chroma") for g in gaps),
            "hue": max(hue_gap(g) for g in gaps)}


def jitter_level(level: str, measured: dict[str, float]) -> dict[str, float] | None:
    """Ranges of a sensitivity level: none → None, measured, 2x (doubled, hue ≤ 0.5), default (0.4/0.4/0.4/0.1)."""
    if level == "none":
        return None
    if level == "default":
        return dict(JITTER_DEFAULT)
    k = {"measured": 1.0, "2x": 2.0}[level]
    return {n: (min(0.5, k * v) if n == "hue" else k * v) for n, v in measured.items()}


# ----------------------------------------------------------------------------------------------------------
# data: runs, rendered sets, splits
# ----------------------------------------------------------------------------------------------------------

def _derived(cache: Path, name: str, key: dict, out: Path, build) -> Path:
    """Build ``out`` with ``build()`` unless ``CACHE/done/derived_<name>.json`` holds the same ``key``."""
    marker = cache / "done" / f"derived_{name}.json"
    saved = read_json(marker)
    if saved == key and (out / "dataset.json").is_file():
        return out
    if out.exists():
        shutil.rmtree(out)
    build()
    marker.parent.mkdir(parents=True, exist_ok=True)
    marker.write_text(json.dumps(key))
    return out


def train_val_split(names: list[str], val_fraction: float, seed: int) -> dict[str, list[str]]:
    """Random train / val (``1 − v`` / ``v``), no test rows."""
    from nvsaug.dataset import random_splits

    return random_splits(names, (1.0 - val_fraction, val_fraction, 0.0), seed)


def make_run(r: Runner, conf: PaperConfig, cache: Path, key: str, n_frames: int) -> Path:
    """``synth`` + ``ingest`` of run ``key``: ``n_frames / rate`` seconds, ingested at ``rate`` (≤ 0.9·fps)."""
    depth, seed, turb = RUNS[key]
    rate = min(conf.rate, 0.9 * conf.fps)
    seconds = n_frames / rate
    run = cache / f"run_{key}"
    r.run(f"synth_{key}", ["synth", "basin", "--out", run, "--seconds", f"{seconds:g}", f"--depth={depth}",
                           "--seed", seed, "--turbidity", turb, "--width", conf.width, "--height", conf.height,
                           "--fps", conf.fps, *([] if conf.pitch is None else [f"--pitch={conf.pitch:g}"])], [run])
    r.run(f"ingest_{key}", ["ingest", run, "--out", cache / key, "--rate", f"{rate:.6g}"], [cache / key],
          key=file_digest(run / "gt_camera_poses.csv"))
    return cache / key


def field_source(r: Runner, conf: PaperConfig, cache: Path, key: str) -> str:
    """The dataset D4's (D7's) field is trained on: D5 for D7; for D4 the one run of ``field_runs`` or their merge
    (``nvsaug merge D1 D2 --out D12``, cached)."""
    if key[:2] == "D7":
        return RENDERED["D7"]
    runs = conf.field_run_list()
    if len(runs) == 1:
        return runs[0]
    tag = "D" + "".join(x[1:] for x in runs)
    r.run(f"merge_{tag}", ["merge", *[cache / x for x in runs], "--out", cache / tag], [cache / tag],
          key={x: dataset_digest(cache / x) for x in runs})
    return tag


def make_rendered(r: Runner, conf: PaperConfig, cache: Path, key: str, n_views: int,
                  policy: str | None = None) -> tuple[Path, dict]:
    """``recon`` → ``train-field`` → ``render-views`` (posegen offsets, trust flagged) of D4 / D7.

    ``⌈o·n⌉`` poses are rendered when trust selects (``min_trust > 0``), else ``n``. If recon or the field
    fails, the views are rendered from the synthetic scene mesh (an oracle renderer, no trust) and the
    returned info says so (``source``)."""
    src = field_source(r, conf, cache, key)
    run0 = RENDERED[key[:2]] if key[:2] == "D7" else conf.field_run_list()[0]
    turb = RUNS[run0][2]
    recon, fld, out = cache / f"recon_{src}", cache / f"field_{src}", cache / f"{key}_all"
    planned = int(math.ceil(conf.trust_oversample * n_views)) if conf.min_trust > 0 else n_views
    posegen = [f"--depth-offsets={conf.depth_offsets}", f"--standoff-offsets={conf.standoff_offsets}", "--count",
               planned, "--width", conf.image_size, "--height", conf.image_size, "--seed", conf.seed,
               "--orientation", policy or conf.orientation,
               *(["--supersample", conf.supersample] if conf.supersample > 1 else [])]
    try:
        # runs merged (D12): every pair is matched, since the sequential window never crosses from one run to the other
        r.run(f"recon_{src}", ["recon", cache / src, "--out", recon, "--max-image-size", conf.recon_max_image_size,
                               "--seed", conf.seed, *(["--threads", conf.recon_threads] if conf.recon_threads else []),
                               *(["--enhance", "clahe"] if turb == "sea" else []),
                               *([] if conf.recon_prior_ba else ["--no-prior-ba"]),
                               *(["--matcher", "exhaustive"] if src not in RUNS else [])], [recon],
              key=dataset_digest(cache / src))
        budget = ["--minutes", conf.field_minutes] if conf.field_minutes else ["--iters", conf.field_iters]
        # the keys hold the field's and the trust score's defaults, so that a change to either redoes these steps
        r.run(f"train_field_{src}", ["train-field", recon, "--out", fld, *budget, "--seed", conf.seed, "--threads",
                                     conf.field_threads, "--quiet"], [fld],
              key={"data": dataset_digest(recon / "dataset"), "field": field_preset("cpu-fast").to_dict()})
        r.run(f"render_{key}", ["render-views", "--field", fld, "--from", recon / "dataset", "--points",
                                recon / "points3D.ply", *posegen, "--min-trust", conf.min_trust, "--low-confidence",
                                "flag", "--device", conf.device, "--out", out], [out],
              key={"field": file_digest(fld / "field.pt"), "trust": asdict(TrustConfig())})
        source = f"field trained on {src}'s recon"
    except StepFailed as e:
        first = str(e).splitlines()
        reason = next((x for x in reversed(first) if x.strip()), first[0])
        r.say(f"!! {first[0]}\n!! {key} falls back to the synthetic scene mesh (render-views --mesh, an oracle)")
        out = cache / f"{key}_mesh_all"
        r.run(f"render_{key}_mesh", ["render-views", "--mesh", cache / f"run_{run0}" / "scene.ply", "--from",
                                     cache / src, *posegen, "--out", out], [out],
              key=dataset_digest(cache / src))
        source = f"mesh (oracle; the field path failed: {reason.strip()[:160]})"
    return out, {"source": source, "field_eval": read_json(fld / "eval.json"), "recon_report": _recon_summary(recon),
                 "render_report": read_json(out / ".render_views" / "report.json"), "planned": planned}


def _recon_summary(recon: Path) -> dict | None:
    rep = read_json(recon / "report.json")
    if not isinstance(rep, dict):
        return None
    return {k: rep[k] for k in ("images_in", "registered", "registered_fraction", "points",
                                "mean_reprojection_error_px") if k in rep}


def select_trusted(all_dir: Path, n_views: int, min_trust: float, seed: int) -> tuple[list[str], dict]:
    """The rendered views with ``trust ≥ min_trust`` (NaN trust counts as untrusted), a seeded uniform subset
    of at most ``n_views``; returns the names (in file order) and the counts by depth offset."""
    from nvsaug.dataset import read_poses_csv

    poses, extra = read_poses_csv(all_dir / "poses.csv", keep_extra=True)
    trust = np.asarray([float(x) if x not in ("", None) else float("nan") for x in extra.get("trust", [])]
                       or [float("nan")] * len(poses), np.float64)
    ok = np.flatnonzero(np.nan_to_num(trust, nan=-1.0) >= min_trust) if min_trust > 0 else np.arange(len(poses))
    rng = np.random.default_rng(seed)
    keep = np.sort(rng.permutation(ok)[:n_views]) if len(ok) > n_views else ok
    offs = extra.get("depth_offset")
    by_off: dict[str, dict] = {}
    if offs:
        trusted = set(ok.tolist())
        for i, o in enumerate(offs):
            d = by_off.setdefault(str(o), {"rendered": 0, "trusted": 0, "kept": 0})
            d["rendered"] += 1
            d["trusted"] += int(i in trusted)
        for i in keep:
            by_off[str(offs[i])]["kept"] += 1
    info = {"rendered": len(poses), "trusted": int(len(ok)), "kept": int(len(keep)), "wanted": int(n_views),
            "min_trust": min_trust, "trust": _summ(trust), "by_depth_offset": by_off}
    return [poses.images[i] for i in keep], info


def _summ(x: np.ndarray) -> dict:
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"n": 0}
    return {"n": int(x.size), "mean": float(x.mean()), "median": float(np.median(x)), "min": float(x.min()),
            "max": float(x.max())}


def prepare_data(r: Runner, conf: PaperConfig, cache: Path, tables: list[str]) -> dict:
    """Every dataset the selected tables need; returns ``{"sets": {key: PATH}, ...}`` (module doc)."""
    n = sizes(conf.scale)
    need_runs = set()
    if "config" in tables:
        need_runs |= {"D1"}
    if "general" in tables:
        need_runs |= {"D1", "D2", "D3"}
    if "sea" in tables:
        need_runs |= {"D5", "D6"}
    data: dict = {"sets": {}, "counts": {}, "rendered": {}, "wanted": n}
    for k in sorted(need_runs):
        r.say(f"[data] {k}: {RUNS[k][2]} basin at z {RUNS[k][0]} m, {n[k]} frames")
        make_run(r, conf, cache, k, n[k])
    sets = data["sets"]

    def tv(key: str, src: Path, names: list[str] | None = None) -> None:
        """Train / val split copy ``<key>_tv`` of ``src`` (all rows or ``names``)."""
        out = cache / f"{key}_tv"
        from nvsaug.dataset import read_dataset

        rows = names if names is not None else list(read_dataset(src).poses.images)
        key_ = {"src": dataset_digest(src), "rows": hashlib.sha256("\n".join(rows).encode()).hexdigest(),
                "v": conf.val_fraction, "seed": conf.seed}
        _derived(cache, f"{key}_tv", key_, out, lambda: linked_dataset(
            src, out, images=rows, splits=train_val_split(rows, conf.val_fraction, conf.seed)))
        sets[key] = out

    def truth(key: str, splits: dict | None = None, suffix: str = "_truth") -> None:
        out = cache / f"{key}{suffix}"
        key_ = {"src": dataset_digest(cache / key), "splits": splits is not None}
        _derived(cache, f"{key}{suffix}", key_, out, lambda: linked_dataset(
            cache / key, out, poses_csv=cache / f"run_{key}" / "gt_camera_poses.csv", splits=splits,
            stage="benchmark-truth"))
        sets[f"{key}{suffix}"] = out

    for k in sorted(need_runs - {"D3", "D6"}):
        tv(k, cache / k)
    for k in sorted(need_runs & {"D3", "D6"}):
        truth(k)
    if "config" in tables:  # D1 with the paper's 60/20/20 split: train/val with ingest labels, test with truth
        from nvsaug.dataset import random_splits, read_dataset

        names = list(read_dataset(cache / "D1").poses.images)
        sp = random_splits(names, (0.6, 0.2, 0.2), conf.seed)
        out = cache / "D1_cfg"
        _derived(cache, "D1_cfg", {"src": dataset_digest(cache / "D1"), "seed": conf.seed}, out,
                 lambda: linked_dataset(cache / "D1", out, splits=sp))
        sets["D1_cfg"] = out
        truth("D1", splits=sp, suffix="_cfg_truth")
    rendered = [(k, pol) for k, pol in conf.d4_keys().items()] if "general" in tables else []
    rendered += [("D7", conf.orientation)] if "sea" in tables else []
    for key, pol in rendered:
        want = n[key[:2]]
        fr = "D5" if key[:2] == "D7" else "+".join(conf.field_run_list())
        r.say(f"[data] {key}: rendered from {fr}'s field, orientation {pol}, {want} views wanted")
        all_dir, info = make_rendered(r, conf, cache, key, want, pol)
        oracle = info["source"].startswith("mesh")
        names, sel = select_trusted(all_dir, want, 0.0 if oracle else conf.min_trust, conf.seed)
        if oracle:
            data.setdefault("notes", []).append(f"{key} rendered from the scene mesh (oracle, no trust): "
                                                f"{info['source']}")
        if not names:
            raise StepFailed(f"{key}: no rendered view has trust ≥ {conf.min_trust} ({sel['rendered']} rendered); "
                             "lower --min-trust or train the field longer (--field-iters)")
        if sel["kept"] < sel["wanted"]:
            r.say(f"  note: {key} keeps {sel['kept']} of {sel['wanted']} wanted views (trust ≥ {conf.min_trust}: "
                  f"{sel['trusted']} of {sel['rendered']} rendered)")
        tv(key, all_dir, names)
        data["rendered"][key] = {**info, "selection": sel, "orientation": pol}
        if key == conf.d4_default() and conf.recon_labels:
            recon = cache / f"recon_{field_source(r, conf, cache, key)}"
            for k in conf.field_run_list():
                sets[f"{k}rl"] = recon_labelled(cache, k, recon)
        if key == conf.d4_default() and conf.oracle:
            for variant in ("clean", "cam"):
                tkey = f"D4true{variant}{conf.d4_tag()}"
                sets[tkey] = true_views(conf, cache, all_dir, names, variant, tkey)
        if key == conf.d4_default() and conf.degrade:  # the degraded copy of the same views
            dkey = f"D4deg{conf.d4_tag()}"
            deg = cache / f"{dkey}_all"
            real = cache / conf.degrade_match
            if conf.degrade_match == "D12":
                field_source(r, replace(conf, field_runs="D1,D2"), cache, key)  # the merge of D1 and D2 (cached)
            elif conf.degrade_match not in ("D1", "D2"):
                raise SystemExit(f"--degrade-match: D1, D2 or D12, got {conf.degrade_match!r}")
            r.run(f"degrade_{key}", ["degrade", all_dir, "--match", real, "--out", deg, "--size", conf.image_size,
                                 "--seed", conf.seed], [deg], key={"gen": dataset_digest(all_dir),
                                                                   "real": dataset_digest(real)})
            tv(dkey, deg, names)
            data["rendered"][dkey] = {**info, "selection": sel, "orientation": pol,
                                         "degradation": read_json(deg / "degradation.json"),
                                         "degradation_file": str(deg / "degradation.json")}
    data["counts"] = {k: count(v) for k, v in sets.items()}
    return data


def true_views(conf: PaperConfig, cache: Path, all_dir: Path, names: list[str], variant: str, key: str) -> Path:
    """``<key>_tv``: the rendered views ``names`` of ``all_dir`` replaced by the true scene at the same poses and
    labels (cached). ``clean``: noise-free truths area-resampled to the render size (what a perfect field gives);
    ``cam``: the frames the runs' camera would record there (``width × height``, drift, noise, JPEG; synth's
    defaults), with the runs' camera in ``dataset.json``."""
    from nvsaug.dataset import read_dataset, write_dataset_files, write_image, write_splits
    from nvsaug.files import staging_dir
    from nvsaug.metrics import resize
    from nvsaug.synth import render_true_views
    from nvsaug.synth.config import SynthConfig

    out = cache / f"{key}_tv"
    ck = {"src": dataset_digest(all_dir), "rows": hashlib.sha256("\n".join(names).encode()).hexdigest(),
          "variant": variant, "size": [conf.width, conf.height], "v": conf.val_fraction, "seed": conf.seed}

    def build() -> None:
        ds = read_dataset(all_dir)
        idx = ds.poses.index()
        poses = ds.poses.subset([idx[n] for n in names])
        cam = SynthConfig(seed=conf.seed, fps=conf.fps) if variant == "cam" else None
        turb = RUNS[conf.field_run_list()[0]][2]
        imgs = render_true_views("basin", poses.matrices(), conf.width, conf.height, turbidity=turb, camera=cam)
        meta = ds.meta
        meta.name = out.name
        meta.provenance = {**meta.provenance, "stage": f"benchmark-truth-{variant}", "poses_from": str(all_dir)}
        if variant == "cam":
            meta.camera = read_dataset(cache / "D1", check_images=False).meta.camera
        with staging_dir(out) as tmp:
            for n, img in zip(names, imgs):
                write_image(tmp / "images" / n, img if variant == "cam" else resize(img, ds.meta.camera.width,
                                                                                    ds.meta.camera.height))
            write_splits(tmp, train_val_split(names, conf.val_fraction, conf.seed))
            write_dataset_files(tmp, meta, poses)

    return _derived(cache, f"{key}_tv", ck, out, build)


def recon_labelled(cache: Path, run: str, recon: Path) -> Path:
    """``<run>rl_tv``: ``<run>_tv``'s registered frames and splits with the labels of ``recon``'s aligned poses
    (its ``dataset/poses.csv``; a merged recon names the frames ``<run>__<image>``); cached."""
    from nvsaug.dataset import Poses, read_dataset, read_poses_csv, read_split

    out = cache / f"{run}rl_tv"
    rec_csv = recon / "dataset" / "poses.csv"
    ck = {"src": dataset_digest(cache / f"{run}_tv"), "recon": file_digest(rec_csv)}

    def build() -> None:
        rec = read_poses_csv(rec_csv)
        idx = rec.index()
        names = read_dataset(cache / f"{run}_tv").poses.images
        name_of = {n: (f"{run}__{n}" if f"{run}__{n}" in idx else n) for n in names}
        keep = [n for n, m in name_of.items() if m in idx]
        sub = rec.subset([idx[name_of[n]] for n in keep])
        kept = set(keep)
        splits = {w: [n for n in read_split(cache / f"{run}_tv", w) if n in kept] for w in ("train", "val")}
        linked_dataset(cache / f"{run}_tv", out, images=keep, splits=splits, stage="benchmark-recon-labels",
                       poses=Poses(keep, sub.t_ns, sub.positions, sub.quats))

    return _derived(cache, f"{run}rl_tv", ck, out, build)


def measure_gaps(conf: PaperConfig, data: dict, cache: Path, tables: list[str]) -> dict:
    """Render-vs-real gap and the measured jitter ranges, D4 vs D1/D2 (general) and D7 vs D5 (sea); cached."""
    out = {}
    pairs = {k: ["D1", "D2"] for k in data["sets"] if k.startswith(D4_VARIANT_PREFIX)} if "general" in tables else {}
    if "sea" in tables:
        pairs["D7"] = ["D5"]
    for gen, reals in pairs.items():
        key = {"gen": dataset_digest(data["sets"][gen]), "reals": {k: dataset_digest(data["sets"][k]) for k in reals},
               "size": conf.image_size, "v": 2}
        path = cache / f"gap_{gen}.json"
        saved = read_json(path)
        if saved and saved.get("key") == key:
            out[gen] = saved["gap"]
            continue
        gs = set_stats(data["sets"][gen], conf.image_size)
        per = {k: gap(set_stats(data["sets"][k], conf.image_size), gs) for k in reals}
        g = {"vs": per, "jitter_measured": jitter_from_gap(list(per.values())), "image_size": conf.image_size}
        path.write_text(json.dumps({"key": key, "gap": g}))
        out[gen] = g
    return out


def rendered_psnr(src: Path, width: int, height: int, turbidity: str) -> tuple[np.ndarray, dict]:
    """PSNR of every render in the rendered dataset ``src`` against a noise-free true render of the basin at its pose
    (``width × height``, the runs' camera, area-resampled to the render size: the render's intrinsics are that
    camera scaled), and the dataset's extra ``poses.csv`` columns (trust, depth_offset, …)."""
    from nvsaug.dataset import read_dataset, read_poses_csv
    from nvsaug.metrics import psnr as image_psnr
    from nvsaug.metrics import resize
    from nvsaug.synth import render_true_views

    ds = read_dataset(src)
    poses, extra = read_poses_csv(src / "poses.csv", keep_extra=True)
    truth = render_true_views("basin", poses.matrices(), width, height, turbidity=turbidity)
    cam = ds.meta.camera
    return np.array([image_psnr(ds.load_image(name), resize(t, cam.width, cam.height))
                     for name, t in zip(poses.images, truth)]), extra


def measure_fidelity(conf: PaperConfig, data: dict, cache: Path, tables: list[str]) -> dict:
    """PSNR of every D4 / D7 render (``{key}_all``: trusted or not) against a noise-free true render at its pose,
    beside its trust, per posegen depth offset; cached. Truth: the basin at the runs' camera (``width × height``,
    70° hfov), area-resampled to the render size, as the render's intrinsics are that camera scaled."""
    from scipy.stats import spearmanr

    from nvsaug.files import atomic_write_text

    out = {}
    keys = ([k for k in conf.d4_keys()] if "general" in tables else []) + (["D7"] if "sea" in tables else [])
    for key, run in [(k, RENDERED[k[:2]]) for k in keys]:
        src = cache / f"{key}_all"
        if not (src / "poses.csv").is_file() or str((data["rendered"].get(key) or {}).get("source", "")).startswith("mesh"):
            continue
        ck = {"poses": file_digest(src / "poses.csv"), "size": [conf.width, conf.height], "v": 2}
        path = cache / f"fidelity_{key}.json"
        saved = read_json(path)
        if saved and saved.get("key") == ck:
            out[key] = saved["fidelity"]
            continue
        psnr, extra = rendered_psnr(src, conf.width, conf.height, RUNS[run][2])
        trust = np.array(extra.get("trust", [np.nan] * len(psnr)), dtype=float)
        offs = np.array(extra.get("depth_offset", [0.0] * len(psnr)), dtype=float)
        kept = trust >= conf.min_trust

        def summ(m):
            return {"n": int(m.sum()), "psnr_mean": float(psnr[m].mean()) if m.any() else None,
                    "psnr_min": float(psnr[m].min()) if m.any() else None, "below_20db": int((psnr[m] < 20).sum()),
                    "trusted": int((m & kept).sum())}

        pol = np.array(extra.get("orientation", ["keep"] * len(psnr)), dtype=object)
        f = {"all": summ(np.ones(len(psnr), bool)), "trusted": summ(kept),
             "by_depth_offset": {f"{o:g}": summ(offs == o) for o in sorted(set(offs.tolist()))},
             "by_orientation": {str(o): summ(pol == o) for o in sorted(set(pol.tolist()))},
             "views": {"psnr": psnr.tolist(), "trust": trust.tolist(), "depth_offset": offs.tolist(),
                       "orientation": pol.tolist()},
             "spearman_trust_psnr": float(spearmanr(trust, psnr).statistic) if np.isfinite(trust).all() else None,
             "min_trust": conf.min_trust}
        atomic_write_text(path, json.dumps({"key": ck, "fidelity": f}))
        out[key] = f
    return out


# ----------------------------------------------------------------------------------------------------------
# rows, models, chains
# ----------------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Row:
    """A table row: a model trained on ``parts`` (or the model of row ``base``, fused with the EKF)."""

    label: str
    parts: tuple[str, ...] = ()
    jitter: str = "none"            # none | measured | 2x | default
    base: str | None = None         # EKF rows: the row whose model is fused
    ekf: bool = False
    config: str | None = None       # None: the table's config
    degrade: str | None = None      # the rendered set whose degradation.json train-pose applies (--degrade-model)


def general_rows(conf: PaperConfig) -> tuple[Row, ...]:
    """D1, D1+D2 (+EKF), one +D4 row per extra policy (keep: the paper's), +D4 (the default policy), +degrade
    (+EKF): the general table (module doc)."""
    rows = [Row("D1", ("D1",)), Row("D1+D2", ("D1", "D2")), Row("D1+D2+EKF", base="D1+D2", ekf=True)]
    rows += [Row(f"+D4 {pol}", ("D1", "D2", k)) for k, pol in conf.d4_keys().items() if k != conf.d4_default()]
    rows.append(Row("+D4", ("D1", "D2", conf.d4_default())))
    if conf.oracle:
        rows += [Row(f"+D4 truth {v}", ("D1", "D2", f"D4true{v}{conf.d4_tag()}")) for v in ("clean", "cam")]
    if conf.recon_labels:
        rows.append(Row("+D4 recon labels", (*(f"{k}rl" for k in conf.field_run_list()), conf.d4_default())))
    last = "+D4"
    if conf.degrade:
        deg = f"D4deg{conf.d4_tag()}"
        if conf.degrade_mode == "copy":
            rows.append(Row("+D4+degrade", ("D1", "D2", deg)))
        elif conf.degrade_mode == "train":
            rows.append(Row("+D4+degrade", ("D1", "D2", conf.d4_default()), degrade=deg))
        else:
            raise SystemExit(f"--degrade-mode: train or copy, got {conf.degrade_mode!r}")
        last = "+D4+degrade"
    rows.append(Row(f"{last}+EKF", base=last, ekf=True))
    return tuple(rows)


def general_steps(rows: tuple[Row, ...]) -> tuple:
    """(from, to, the paper's relative change or None) of the general table's rows."""
    labels = [r.label for r in rows]
    steps = [("D1", "D1+D2", None), ("D1+D2", "D1+D2+EKF", None)]
    steps += [("D1+D2", lb, PAPER["d4"]) for lb in labels if lb.startswith("+D4") and "degrade" not in lb
              and "truth" not in lb and "recon labels" not in lb and not lb.endswith("EKF")]
    steps += [("+D4", lb, None) for lb in labels if lb.startswith(("+D4 truth", "+D4 recon labels"))]
    if "+D4+degrade" in labels:
        steps.append(("+D4", "+D4+degrade", None))
    ekf = next(lb for lb in labels if lb.startswith("+D4") and lb.endswith("+EKF"))
    steps.append((ekf[:-4], ekf, PAPER["ekf"]))
    return tuple(steps)


def steps_of_table(table: str, rows: tuple[Row, ...], conf: PaperConfig) -> tuple:
    """The (from, to, paper's change) steps of one table: general (:func:`general_steps`), sea or jitter."""
    if table == "general":
        return general_steps(rows)
    if table == "sea":
        return SEA_STEPS
    return tuple(("none", lv, PAPER["jitter"] if lv == "measured" else None) for lv in conf.jitter_list()
                 if lv != "none")


SEA_ROWS = (Row("D5", ("D5",), "measured"), Row("D5+D7", ("D5", "D7"), "measured"),
            Row("D5+D7+EKF", base="D5+D7", ekf=True))
SEA_STEPS = (("D5", "D5+D7", None), ("D5+D7", "D5+D7+EKF", None))


def config_rows() -> tuple[Row, ...]:
    return tuple(Row(c, ("D1_cfg",), config=c) for c in CONFIGS)


def jitter_rows(levels: list[str], d4: str = "D4") -> tuple[Row, ...]:
    return tuple(Row(lv, ("D1", "D2", d4), lv) for lv in levels)


def config_args(conf: PaperConfig, name: str) -> list:
    """train-pose options of a named config: exact (``--paper-configs``, 224²) or the CPU variant (module doc),
    with the lr of its optimizer (``lr`` for Adam, ``lr_sgd`` for SGD)."""
    from nvsaug.trainers.config import NAMED_CONFIGS

    named = NAMED_CONFIGS[name]
    lr = ["--lr", conf.lr_sgd if named["optimizer"] == "sgd" else conf.lr]
    if conf.paper_configs:
        return ["--config", name, "--image-size", 224, *lr]
    bb = ["--backbone", conf.backbone] if named["backbone"] == "resnet50" else []  # GoogLeNet stays
    return ["--config", name, *bb, "--image-size", conf.image_size, *lr]


@dataclass
class Model:
    """One training run (shared by every row that uses it)."""

    name: str
    config: str
    parts: tuple[str, ...]
    jitter: dict | None
    seed: int
    test: str                       # test set argument (PATH or PATH:test)
    degrade: Path | None = None     # degradation.json applied at training time
    fuse: bool = False
    n_train: int = 0
    n_val: int = 0

    def cost(self, size: int) -> float:
        return self.n_train * size * size


def model_name(table: str, config: str, parts: tuple[str, ...], jitter: str, seed: int,
               degrade: str | None = None, degrade_prob: float = 0.5) -> str:
    prob = "" if degrade_prob == 0.5 else f"_p{degrade_prob:g}".replace(".", "")  # the default keeps earlier names
    deg = f"_trdeg{degrade.removeprefix('D4deg')}{prob}" if degrade else ""
    return f"{'cfg' if table == 'config' else 'gen'}_{config}_{'_'.join(parts)}_{jitter}{deg}_s{seed}"


def plan_models(conf: PaperConfig, data: dict, gaps: dict, tables: dict[str, tuple[Row, ...]], cfg: str,
                cache: Path) -> tuple[dict[str, Model], dict]:
    """Every model the tables need (deduplicated) and ``(table, row, seed) → model name``."""
    from nvsaug.dataset import read_split

    sets = data["sets"]
    models: dict[str, Model] = {}
    where: dict = {}
    for table, rows in tables.items():
        byl = {rw.label: rw for rw in rows}
        for rw in rows:
            src = byl[rw.base] if rw.ekf else rw
            c = src.config or cfg
            ref = "D7" if table == "sea" else conf.d4_default()
            jit = jitter_level(src.jitter, gaps[ref]["jitter_measured"]) if src.jitter != "none" else None
            test = f"{sets['D1_cfg_truth']}:test" if table == "config" else str(
                sets["D6_truth" if table == "sea" else "D3_truth"])
            for s in range(conf.seeds):
                name = model_name(table, c, src.parts, src.jitter, s, src.degrade, conf.degrade_prob)
                if name not in models:
                    n_tr = sum(len(read_split(sets[p], "train")) for p in src.parts)
                    n_va = sum(len(read_split(sets[p], "val")) for p in src.parts)
                    deg = Path(data["rendered"][src.degrade]["degradation_file"]) if src.degrade else None
                    models[name] = Model(name, c, src.parts, jit, s, test, deg, n_train=n_tr, n_val=n_va)
                models[name].fuse |= rw.ekf
                where[(table, rw.label, s)] = name
    return models, where


def _ekf_record(fdir: Path) -> dict:
    """The raw and fused metrics of a finished ``fuse`` step."""
    f = json.loads((fdir / "metrics.json").read_text())
    return {"raw": pick_metrics(f["raw"]), "fused": pick_metrics(f["fused"]), "gate": f.get("gate"),
            "fused_dir": str(fdir)}


def run_model(r: Runner, conf: PaperConfig, data: dict, m: Model, cache: Path) -> dict:
    """train-pose → eval-pose (→ fuse) of one model; returns its record (module doc, "Training")."""
    sets = data["sets"]
    mdir, edir, fdir = cache / "models" / m.name, cache / "eval" / m.name, cache / "fuse" / m.name
    train = [a for p in m.parts for a in ("--train", f"{sets[p]}:train")]
    val = [a for p in m.parts for a in ("--val", f"{sets[p]}:val")]
    jit = ["--no-jitter"] if m.jitter is None else [
        "--jitter", "--jitter-brightness", f"{m.jitter['brightness']:.4f}", "--jitter-contrast",
        f"{m.jitter['contrast']:.4f}", "--jitter-saturation", f"{m.jitter['saturation']:.4f}", "--jitter-hue",
        f"{m.jitter['hue']:.4f}"]
    th = ["--threads", conf.threads]
    deg = [] if m.degrade is None else ["--degrade-model", m.degrade, "--degrade-prob", conf.degrade_prob]
    test_dir = Path(m.test.rsplit(":", 1)[0] if m.test.endswith(":test") else m.test)
    key = {p: dataset_digest(sets[p]) for p in m.parts}
    if m.degrade is not None:
        key["degradation"] = file_digest(m.degrade)
    r.run(f"train_{m.name}", ["train-pose", *train, *val, "--out", mdir, *config_args(conf, m.config), "--d", conf.d,
                              "--batch-size", conf.batch_size, "--epochs", conf.epochs, "--patience", conf.patience,
                              "--lr-drop", conf.lr_drop, "--lr-drop-patience", conf.lr_drop_patience,
                              "--seed", m.seed, *jit, *deg, "--device", conf.device, *th], [mdir], key=key)
    (mdir / "checkpoint_last.pt").unlink(missing_ok=True)  # resume state (3× the model): never used here
    key = {"model": file_digest(mdir / "model.pt"), "test": dataset_digest(test_dir)}
    r.run(f"eval_{m.name}", ["eval-pose", mdir, m.test, "--out", edir, "--device", conf.device, *th], [edir], key=key)
    rec = model_record(mdir, edir)
    if m.fuse:
        r.run(f"fuse_{m.name}", ["fuse", mdir, m.test, "--out", fdir, "--mc-samples", conf.mc_samples, "--gate-prob",
                                 conf.gate_prob, "--device", conf.device], [fdir], key=key)
        rec["ekf"] = _ekf_record(fdir)
    return rec


def model_record(mdir: Path, edir: Path) -> dict:
    """Training summary (epochs, best epoch, early stop, final training loss) + test metrics of one model."""
    s = json.loads((mdir / "train_summary.json").read_text())
    m = json.loads((edir / "metrics.json").read_text())
    final = s.get("final_train_loss")
    if final is None:  # summaries written before train-pose reported it: the last history.csv row
        hist = (mdir / "history.csv").read_text().splitlines()
        final = float(hist[-1].split(",")[1]) if len(hist) > 1 else None
    return {"L_m": m["L_m"], "median_L_p_m": m["median_pos_err_m"], "median_L_theta_deg": m["median_ang_err_deg"],
            "mean_L_m": m["mean_L_m"], "n_test": m["n_images"], "epochs_run": s["epochs_run"],
            "best_epoch": s["best_epoch"], "stopped_early": s["stopped_early"], "final_train_loss": final,
            "best_val_loss": s["best_val_loss"], "train_wall_s": s["wall_s"], "n_train": s["data"]["n_train"],
            "n_val": s["data"]["n_val"], "inference_ms_batch1": m.get("inference_ms_per_image_batch1"),
            "inference_ms_batched": m.get("inference_ms_per_image_batched"), "predictions": str(edir / "predictions.csv"),
            "config": {k: s["config"][k] for k in ("name", "arch", "backbone", "colour", "loss", "image_size", "jitter",
                                                   "jitter_brightness", "jitter_contrast", "jitter_saturation",
                                                   "jitter_hue")}}


def cached_record(m: Model, cache: Path) -> dict | None:
    """The record of a model whose train / eval (/ fuse) steps finished earlier, or None."""
    mdir, edir, fdir = cache / "models" / m.name, cache / "eval" / m.name, cache / "fuse" / m.name
    if not ((mdir / "train_summary.json").is_file() and (edir / "metrics.json").is_file()):
        return None
    rec = model_record(mdir, edir)
    if m.fuse and (fdir / "metrics.json").is_file():
        rec["ekf"] = _ekf_record(fdir)
    return rec


def run_models(r: Runner, conf: PaperConfig, data: dict, models: dict[str, Model], cache: Path) -> tuple[dict, dict]:
    """Every model, seed by seed and the costliest first within a seed (a run cut short has whole seeds),
    ``conf.jobs`` at once; a failed model is recorded, the rest go on."""
    order = sorted(models.values(), key=lambda m: (m.seed, -m.cost(conf.image_size)))
    recs, failed = {}, {}
    if conf.collect_only:
        for m in order:
            rec = cached_record(m, cache)
            if rec is None:
                failed[m.name] = "not trained (--collect-only)"
            else:
                recs[m.name] = rec
        return recs, failed
    jobs = 1 if conf.inprocess else max(1, conf.jobs)
    t0, done = time.perf_counter(), 0

    def one(m: Model):
        return m.name, run_model(r, conf, data, m, cache)
    if jobs == 1:
        results = []
        for m in order:
            try:
                results.append(one(m))
            except StepFailed as e:
                failed[m.name] = str(e)
                r.say(f"!! {e}")
            done += 1
            r.say(f"[train] {done}/{len(order)} models, {time.perf_counter() - t0:.0f} s")
    else:
        results = []
        with ThreadPoolExecutor(max_workers=jobs) as ex:
            futs = {ex.submit(one, m): m for m in order}
            for fu in as_completed(futs):
                try:
                    results.append(fu.result())
                except StepFailed as e:
                    failed[futs[fu].name] = str(e)
                    r.say(f"!! {e}")
                done += 1
                r.say(f"[train] {done}/{len(order)} models, {time.perf_counter() - t0:.0f} s")
    recs.update(dict(results))
    return recs, failed


# ----------------------------------------------------------------------------------------------------------
# tables
# ----------------------------------------------------------------------------------------------------------

CELL_KEYS = ("L_m", "median_L_p_m", "median_L_theta_deg")
INFO_KEYS = ("epochs_run", "best_epoch", "final_train_loss", "train_wall_s", "inference_ms_batch1", "n_train", "n_val")


def seed_cell(rec: dict, row: Row) -> dict:
    """One (row, seed) cell: the test metrics (EKF rows: the fused ones, with the raw L) and the training info."""
    if row.ekf:
        f = rec["ekf"]["fused"]
        cell = {k: f[k] for k in CELL_KEYS}
        cell["raw_L_m"] = rec["ekf"]["raw"]["L_m"]
        gate = rec["ekf"].get("gate") or {}
        cell["gate_rejected"] = {ch: gate[ch]["rejected"] for ch in ("position", "orientation", "compass", "altimeter")
                                 if isinstance(gate.get(ch), dict)}
    else:
        cell = {k: rec[k] for k in CELL_KEYS}
    cell.update({k: rec.get(k) for k in INFO_KEYS})
    cell["n_test"] = rec.get("n_test")
    cell["stopped_early"] = rec.get("stopped_early")
    cell["config"] = rec.get("config")
    return cell


def build_table(name: str, rows: tuple[Row, ...], where: dict, recs: dict, seeds: int,
                steps: tuple = ()) -> dict:
    """``{"rows": [{"label", "seeds": {seed: cell}, "agg": {key: mean_std}}], "steps": [...]}`` (module doc)."""
    out_rows = []
    for rw in rows:
        cells = {}
        for s in range(seeds):
            m = where.get((name, rw.label, s))
            if m in recs and (not rw.ekf or "ekf" in recs[m]):
                cells[s] = seed_cell(recs[m], rw)
        agg = {k: mean_std([c.get(k) for c in cells.values()]) for k in (*CELL_KEYS, *INFO_KEYS, "raw_L_m")}
        out_rows.append({"label": rw.label, "parts": list((rw.parts or ())), "jitter": rw.jitter, "ekf": rw.ekf,
                         "base": rw.base, "config": rw.config, "model": [where.get((name, rw.label, s))
                                                                         for s in range(seeds)],
                         "seeds": {str(s): c for s, c in cells.items()}, "agg": agg})
    return {"rows": out_rows, "steps": table_steps(out_rows, steps)}


def table_steps(rows: list[dict], steps: tuple) -> list[dict]:
    """Relative change of L for each step a → b: of the seed means, per-seed paired, and the paper's."""
    by = {r["label"]: r for r in rows}
    out = []
    for a, b, paper in steps:
        if a not in by or b not in by:
            continue
        La = {int(s): c["L_m"] for s, c in by[a]["seeds"].items()}
        Lb = {int(s): c["L_m"] for s, c in by[b]["seeds"].items()}
        out.append({"from": a, "to": b, "L_from": by[a]["agg"]["L_m"]["mean"], "L_to": by[b]["agg"]["L_m"]["mean"],
                    "change": rel_change(by[a]["agg"]["L_m"]["mean"], by[b]["agg"]["L_m"]["mean"]),
                    "paired": paired_change(La, Lb), "paper": paper})
    return out


def missing_cells(res: dict) -> list[str]:
    """Every (table, row, seed) the run should have and the JSON lacks ("" when complete)."""
    miss = []
    seeds = res["config"]["seeds"]
    for t, tab in res["tables"].items():
        for rw in tab["rows"]:
            for s in range(seeds):
                c = rw["seeds"].get(str(s))
                if c is None or any(c.get(k) is None or not np.isfinite(c[k]) for k in CELL_KEYS):
                    miss.append(f"{t}/{rw['label']}/seed {s}")
    return miss


def headline(res: dict) -> str | None:
    """One sentence: does D4 help at the unseen depth, and by how much (from the general table), per policy."""
    tab = res["tables"].get("general")
    if not tab:
        return None
    parts = []
    for st in tab["steps"]:
        if st["from"] != "D1+D2" or not st["to"].startswith("+D4") or st["change"] is None:
            continue
        p = st["paired"]
        per = p.get("per_seed") or []
        every = (" (lower on every seed)" if per and all(x < 0 for x in per) else
                 " (higher on every seed)" if per and all(x > 0 for x in per) else "")
        parts.append(f"{st['to']} {fmt_pct(st['change'])}{every}")
    deg = next((s for s in tab["steps"] if s["to"] == "+D4+degrade"), None)
    if deg and deg["change"] is not None:
        parts.append(f"+degrade vs +D4 {fmt_pct(deg['change'])}")
    if not parts:
        return None
    return ("At the unseen depth (D3, −4 m) against D1+D2: " + "; ".join(parts) + " (the paper: +D4 −30 %).")


#: the paper's configuration findings: (claim, [(worse, better), ...]) — "better" should have the lower L
CONFIG_FINDINGS = (
    ("the d-loss beats the β-loss", (("C1", "C3"),)),
    ("colour beats grayscale", (("C2", "C3"),)),
    ("ResNet50 beats GoogLeNet", (("C3", "C4"), ("C5", "C6"))),
    ("CNN+LSTM beats CNN", (("C3", "C5"), ("C4", "C6"))),
)


def config_findings(res: dict) -> list[str]:
    """One line per finding of the paper's configuration table: holds on every seed / on the mean / not here."""
    tab = res["tables"].get("config")
    if not tab:
        return []
    by = {r["label"]: r for r in tab["rows"]}
    out = []
    for claim, pairs in CONFIG_FINDINGS:
        parts, verdicts = [], []
        for a, b in pairs:
            if a not in by or b not in by or by[a]["agg"]["L_m"]["mean"] is None or by[b]["agg"]["L_m"]["mean"] is None:
                parts.append(f"{a} → {b}: missing")
                verdicts.append(None)
                continue
            La = {int(s): c["L_m"] for s, c in by[a]["seeds"].items()}
            Lb = {int(s): c["L_m"] for s, c in by[b]["seeds"].items()}
            per = paired_change(La, Lb)["per_seed"]
            ch = rel_change(by[a]["agg"]["L_m"]["mean"], by[b]["agg"]["L_m"]["mean"])
            every = bool(per) and all(x < 0 for x in per)
            verdicts.append("every seed" if every else "mean" if ch is not None and ch < 0 else "no")
            parts.append(f"{a} {by[a]['agg']['L_m']['mean']:.3f} → {b} {by[b]['agg']['L_m']['mean']:.3f} m "
                         f"({fmt_pct(ch)}; per seed " + ", ".join(fmt_pct(x) for x in per) + ")")
        if all(v == "every seed" for v in verdicts):
            word = "holds here on every seed"
        elif all(v in ("every seed", "mean") for v in verdicts):
            word = "holds here on the mean, not on every seed"
        elif any(v in ("every seed", "mean") for v in verdicts):
            word = "holds here in part"
        else:
            word = "does not hold here"
        out.append(f"{claim}: {word} — " + "; ".join(parts))
    return out


def convergence_note(res: dict) -> str | None:
    """The models not converged by the rule "the best epoch falls before the last 3 epochs of the cap" (epochs are
    counted from 0: with a cap of 40 the best must be epoch 36 or earlier)."""
    cap = res["config"]["epochs"]
    recs = res.get("models") or {}
    late = sorted(n for n, r in recs.items() if r.get("best_epoch") is not None and r["best_epoch"] >= cap - 3)
    return (f"{len(recs) - len(late)} of {len(recs)} models converged (best epoch ≤ {cap - 4}, counted from 0, of a "
            f"cap of {cap})"
            + (f"; not: {', '.join(late)}" if late else ""))


def ekf_notes(res: dict) -> list[str]:
    """Per EKF row: fused vs raw L and how many measurements the χ² gate rejected (mean over seeds)."""
    out = []
    for t, tab in res["tables"].items():
        for rw in tab["rows"]:
            if not rw["ekf"] or not rw["seeds"]:
                continue
            cells = list(rw["seeds"].values())
            n = cells[0].get("n_test") or 0
            rej = {ch: float(np.mean([c.get("gate_rejected", {}).get(ch, 0) for c in cells]))
                   for ch in ("position", "orientation", "altimeter", "compass")}
            out.append(f"{t} {rw['label']}: L raw {rw['agg']['raw_L_m']['mean']:.3f} → fused "
                       f"{rw['agg']['L_m']['mean']:.3f} m; χ² gate rejected (mean per seed) "
                       + ", ".join(f"{ch} {v:.1f}" for ch, v in rej.items()) + (f" of {n} frames" if n else ""))
    return out


def jitter_note(res: dict) -> str | None:
    """Numbers behind the jitter result: L per level, the measured gap and what colour jitter does not cover."""
    jt, g = res["tables"].get("jitter"), (res.get("gaps") or {}).get("D4")
    if not jt or not g:
        return None
    L = {r["label"]: r["agg"]["L_m"]["mean"] for r in jt["rows"]}
    tl = {r["label"]: r["agg"]["final_train_loss"]["mean"] for r in jt["rows"]}
    ep = {r["label"]: r["agg"]["epochs_run"]["mean"] for r in jt["rows"]}
    if L.get("none") is None or L.get("measured") is None:
        return None
    ch = rel_change(L["none"], L["measured"])
    worst = max(g["vs"].values(), key=lambda v: abs((v["brightness"]["ratio"] or 1) - 1))
    word = "hurts" if ch is not None and ch > 0 else "helps"
    parts = [f"measured jitter {word}: L {L['none']:.3f} → {L['measured']:.3f} m ({fmt_pct(ch)})"]
    if "2x" in L and L["2x"] is not None:
        parts.append(f"2× range {L['2x']:.3f} m ({fmt_pct(rel_change(L['none'], L['2x']))})")
    parts.append("gap D4/real: brightness ×{:.2f}, contrast ×{:.2f}, chroma ×{:.2f}, hue {:+.0f}° (covered by "
                 "colour jitter); sharpness ×{:.2f}, noise ×{:.2f} (not covered)".format(
                     worst["brightness"]["ratio"] or float("nan"), worst["contrast"]["ratio"] or float("nan"),
                     worst["chroma"]["ratio"] or float("nan"), worst["hue_deg"]["diff"],
                     worst["sharpness"]["ratio"] or float("nan"), worst["noise"]["ratio"] or float("nan")))
    if tl.get("none") is not None and tl.get("measured") is not None:
        parts.append(f"final training loss {tl['none']:.3f} (none) vs {tl['measured']:.3f} (measured), epochs "
                     f"{ep['none']:.1f} vs {ep['measured']:.1f}")
    return "; ".join(parts)


# ----------------------------------------------------------------------------------------------------------
# printing and plots
# ----------------------------------------------------------------------------------------------------------

def print_tables(res: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console(width=170)
    conf = res["config"]
    titles = {"config": "configuration table C1–C6 on D1 (60/20/20; test = D1's 20 % with true poses)",
              "general": f"generalization to D3 (z −4 m, true poses), config {res['general_config']}",
              "sea": f"sea table: train D5 (−1.5 m), test D6 (−4 m), config {res['general_config']}, jitter measured",
              "jitter": "jitter sensitivity: D1+D2+D4 on D3"}
    for t, tab in res["tables"].items():
        size = "paper configs 224²" if conf["paper_configs"] else f"CPU configs {conf['image_size']}²"
        tb = Table(title=f"{titles[t]} — mean ± std over {conf['seeds']} seeds, scale {conf['scale']:g}, {size}")
        cols = ["row", "N train/val", "L (m)", "L_p (m)", "L_θ (°)", "epochs (best)", "final train loss"]
        cols += ["ms/img (batch 1)"] if t == "config" else ["Δ L (ours)", "paired Δ", "paper Δ"]
        for c in cols:
            tb.add_column(c, justify="left" if c == "row" else "right")
        steps = {s["to"]: s for s in tab["steps"]}
        for rw in tab["rows"]:
            a = rw["agg"]
            lab = rw["label"] + (f" [{_cfg_desc(rw)}]" if t == "config" else "")
            if t == "jitter":
                j = res["jitter_ranges"].get(rw["label"])
                lab += " (" + ("off" if j is None else "b {brightness:.2f} c {contrast:.2f} s {saturation:.2f} "
                                                        "h {hue:.3f}".format(**j)) + ")"
            ntv = (f"{a['n_train']['mean']:.0f}/{a['n_val']['mean']:.0f}" if a["n_train"]["mean"] is not None else "—")
            ep = (f"{a['epochs_run']['mean']:.1f} ({a['best_epoch']['mean']:.1f})"
                  if a["epochs_run"]["mean"] is not None else "—")
            cells = [lab, ntv, fmt_ms(a["L_m"]), fmt_ms(a["median_L_p_m"]), fmt_ms(a["median_L_theta_deg"], 2), ep,
                     fmt_ms(a["final_train_loss"])]
            if t == "config":
                cells.append(fmt_ms(a["inference_ms_batch1"], 1))
            else:
                s = steps.get(rw["label"])
                if t == "jitter" and rw["label"] != "none":
                    s = next((x for x in tab["steps"] if x["to"] == rw["label"]), None)
                cells += [f"{fmt_pct(s['change'])} vs {s['from']}" if s else "",
                          f"{fmt_pct(s['paired']['mean'])} ± {100 * (s['paired']['std'] or 0):.1f} %" if s and
                          s["paired"]["mean"] is not None else "",
                          fmt_pct(s.get("paper")) if s else ""]
            tb.add_row(*cells)
        con.print(tb)
        con.print(per_seed_table(t, tab, conf["seeds"]))
    for gen, g in (res.get("gaps") or {}).items():
        tg = Table(title=f"render-vs-real gap, {gen} vs real, at {g['image_size']}² (as the network sees it); "
                         f"measured jitter: " + ", ".join(f"{k} {v:.3f}" for k, v in g["jitter_measured"].items()))
        for c in ("statistic", *[f"{k} (real)" for k in g["vs"]], f"{gen} (rendered)", *[f"{gen}/{k}" for k in g["vs"]]):
            tg.add_column(c, justify="left" if c == "statistic" else "right")
        first = next(iter(g["vs"].values()))
        for k in STATS:  # signed Lab casts: the difference; the other statistics: the ratio
            rel = [(f"{v[k]['diff']:+.2f}" if k.startswith("cast") else
                    f"×{v[k]['ratio']:.3f}" if v[k]["ratio"] is not None else "—") for v in g["vs"].values()]
            tg.add_row(k, *[f"{v[k]['real_mean']:.4g}" for v in g["vs"].values()], f"{first[k]['generated_mean']:.4g}",
                       *rel)
        tg.add_row("hue of cast (°)", *[f"{v['hue_deg']['real']:.1f}" for v in g["vs"].values()],
                   f"{first['hue_deg']['generated']:.1f}", *[f"{v['hue_deg']['diff']:+.1f}°" for v in g["vs"].values()])
        con.print(tg)
    for gen, f in (res.get("fidelity") or {}).items():
        tf = Table(title=f"{gen} renders against true renders at their poses (PSNR dB), per depth offset; "
                         f"Spearman(trust, PSNR) {f['spearman_trust_psnr']:.2f}")
        for c in ("depth offset (m)", "renders", "PSNR mean", "worst", "< 20 dB", f"trust ≥ {f['min_trust']}"):
            tf.add_column(c, justify="right")
        for lbl, v in [*f["by_depth_offset"].items(), *[(f"policy {k}", v) for k, v in
                                                         (f.get("by_orientation") or {}).items()],
                       ("all", f["all"]), ("trusted", f["trusted"])]:
            tf.add_row(lbl, str(v["n"]), *(f"{v[k]:.2f}" if v[k] is not None else "—" for k in ("psnr_mean", "psnr_min")),
                       str(v["below_20db"]), str(v["trusted"]))
        con.print(tf)
    for k, v in res["data"]["rendered"].items():
        s = v["selection"]
        con.print(f"{k} ({v['source']}): {s['kept']} views kept of {s['wanted']} wanted; trust ≥ {s['min_trust']}: "
                  f"{s['trusted']} of "
                  f"{s['rendered']} rendered (trust median {s['trust'].get('median', float('nan')):.2f}); by depth "
                  f"offset: {s['by_depth_offset']}; field held-out PSNR "
                  f"{(v.get('field_eval') or {}).get('eval_psnr', float('nan')):.1f} dB")
    con.print("data (frames): " + ", ".join(f"{k} {n}" for k, n in res["data"]["counts"].items()))
    con.print("the paper's absolute table values are not in this repository; shown are its relative claims "
              "(+D4 −30 %, +jitter −61.5 %, +EKF 0.20 → 0.11 m)")
    for line in (res.get("headline"), *res.get("config_findings", []), res.get("convergence"), res.get("jitter_note"),
                 *res.get("ekf_notes", []), *res.get("notes", [])):
        if line:
            con.print(f"• {line}")


def per_seed_table(name: str, tab: dict, seeds: int):
    """Each row's L per seed with its epochs run and best epoch (``L (epochs/best)``; EKF rows: fused L)."""
    from rich.table import Table

    t = Table(title=f"{name}: L (m) per seed (epochs run / best epoch)")
    t.add_column("row")
    for s in range(seeds):
        t.add_column(f"seed {s}", justify="right")
    for rw in tab["rows"]:
        cells = []
        for s in range(seeds):
            c = rw["seeds"].get(str(s))
            if not c:
                cells.append("—")
                continue
            ep = "" if rw["ekf"] or c.get("epochs_run") is None else f" ({c['epochs_run']}/{c['best_epoch']})"
            cells.append(f"{c['L_m']:.3f}{ep}")
        t.add_row(rw["label"], *cells)
    return t


def _cfg_desc(rw: dict) -> str:
    """``arch backbone loss colour`` of a config row (from its first seed's checkpoint config)."""
    c = next(iter(rw["seeds"].values()), {}).get("config") if rw["seeds"] else None
    return "" if not c else f"{c['arch']} {c['backbone']} {c['loss']} {c['colour']}"


def _errors_of(csv_path: Path, truth: Path | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(position m, angle deg) errors: eval-pose's predictions.csv, or a fused poses.csv against ``truth``."""
    import csv

    from nvsaug.dataset import read_dataset, read_poses_csv
    from nvsaug.trainers.evaluate import pose_errors

    if truth is None:
        with open(csv_path) as fh:
            rows = list(csv.DictReader(fh))
        return (np.array([float(r["pos_err_m"]) for r in rows]), np.array([float(r["ang_err_deg"]) for r in rows]))
    pred, gt = read_poses_csv(csv_path), read_dataset(truth).poses
    idx = gt.index()
    sub = gt.subset([idx[n] for n in pred.images])
    return pose_errors(sub.positions, sub.quats, pred.positions, pred.quats)


def plot_cdfs(res: dict, recs: dict, out_dir: Path) -> list[str]:
    """``cdf_<table>.png``: position and angle error CDFs per row (test frames of all seeds pooled)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nvsaug.files import atomic_write_figure

    paths = []
    for t, tab in res["tables"].items():
        fig, axes = plt.subplots(1, 2, figsize=(11, 4), dpi=100)
        for rw in tab["rows"]:
            pe, ae = [], []
            for s, name in enumerate(rw["model"]):
                rec = recs.get(name)
                if rec is None or str(s) not in rw["seeds"]:
                    continue
                if rw["ekf"]:
                    fd = Path(rec["ekf"]["fused_dir"])
                    p, a = _errors_of(fd / "poses.csv", Path(res["data"]["sets"]["D6_truth" if t == "sea" else "D3_truth"]))
                else:
                    p, a = _errors_of(Path(rec["predictions"]))
                pe.append(p)
                ae.append(a)
            if not pe:
                continue
            for ax, e in zip(axes, (np.concatenate(pe), np.concatenate(ae))):
                x = np.sort(e)
                ax.step(x, np.arange(1, len(x) + 1) / len(x), where="post", label=rw["label"])
        for ax, xl in zip(axes, ("position error L_p (m)", "angle error L_θ (deg)")):
            ax.set_xlabel(xl)
            ax.set_ylabel("fraction of test frames")
            ax.set_ylim(0, 1.01)
            ax.grid(alpha=0.3)
            ax.legend(loc="lower right", fontsize=8)
        fig.suptitle(f"{t}: error CDF per row (all seeds pooled)")
        fig.tight_layout()
        paths.append(str(atomic_write_figure(fig, out_dir / f"cdf_{t}.png")))
    return paths


def plot_trajectory(res: dict, recs: dict, out_dir: Path) -> str | None:
    """``trajectory_D3.png``: truth, raw regressor and EKF of the general table's last EKF row (seed 0)."""
    tab = res["tables"].get("general")
    if not tab:
        return None
    rw = next((r for r in tab["rows"][::-1] if r["ekf"]), None)
    rec = recs.get(rw["model"][0]) if rw else None
    if not rec or "ekf" not in rec:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nvsaug.dataset import read_dataset, read_poses_csv
    from nvsaug.files import atomic_write_figure

    fd = Path(rec["ekf"]["fused_dir"])
    gt = read_dataset(res["data"]["sets"]["D3_truth"]).poses
    fused, raw = read_poses_csv(fd / "poses.csv"), read_poses_csv(fd / "regressor.csv")
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2), dpi=100)
    for P, lab, st in ((gt, "truth", "-k"), (raw, "raw regressor", ".C0"), (fused, "+EKF", "-C3")):
        sub = P.subset(np.argsort(P.t_ns, kind="stable"))
        t = (sub.t_ns - gt.t_ns.min()) * 1e-9
        a1.plot(sub.positions[:, 0], sub.positions[:, 1], st, lw=1, ms=3, label=lab)
        a2.plot(t, sub.positions[:, 2], st, lw=1, ms=3, label=lab)
    a1.set_xlabel("x east (m)")
    a1.set_ylabel("y north (m)")
    a1.axis("equal")
    a2.set_xlabel("time (s)")
    a2.set_ylabel("z (m)")
    for a in (a1, a2):
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle(f"D3 (−4 m): truth, raw regressor and {rw['label']} (seed 0)")
    fig.tight_layout()
    return str(atomic_write_figure(fig, out_dir / "trajectory_D3.png"))


# ----------------------------------------------------------------------------------------------------------
# main
# ----------------------------------------------------------------------------------------------------------

def pick_general_config(conf: PaperConfig, tables: dict) -> str:
    if conf.general_config.lower() != "best":
        return conf.general_config.upper()
    tab = tables.get("config")
    if not tab:
        raise SystemExit("--general-config best needs the config table (--tables config,...)")
    best = min((r for r in tab["rows"] if r["agg"]["L_m"]["mean"] is not None), key=lambda r: r["agg"]["L_m"]["mean"])
    return best["label"]


def run(conf: PaperConfig, cache: Path, out_dir: Path, quick: bool) -> dict:
    t0 = time.perf_counter()
    tables = conf.table_list()
    r = Runner(cache, conf.threads, inprocess=conf.inprocess)
    res: dict = {"notes": [], "quick": quick, "config": asdict(conf)}
    r.say(f"[paper] scale {conf.scale:g}: sizes {sizes(conf.scale)}; tables {tables}; {conf.seeds} seeds; "
          f"{'in-process' if conf.inprocess else f'{conf.jobs} job(s)'}")
    data = prepare_data(r, conf, cache, tables)
    res["data"] = {**data, "sets": {k: str(v) for k, v in data["sets"].items()}}
    res["notes"] += data.get("notes", [])
    t_data = time.perf_counter() - t0
    gaps = measure_gaps(conf, data, cache, tables)
    res["gaps"] = gaps
    res["fidelity"] = measure_fidelity(conf, data, cache, tables)
    row_sets: dict[str, tuple[Row, ...]] = {}
    built: dict = {}
    recs: dict = {}
    failed: dict = {}
    if "config" in tables:  # first: --general-config best reads it
        row_sets["config"] = config_rows()
        models, where = plan_models(conf, data, gaps, {"config": row_sets["config"]}, "C6", cache)
        rc, fl = run_models(r, conf, data, models, cache)
        recs.update(rc)
        failed.update(fl)
        built["config"] = build_table("config", row_sets["config"], where, recs, conf.seeds)
    cfg = pick_general_config(conf, built)
    res["general_config"] = cfg
    rest: dict[str, tuple[Row, ...]] = {}
    if "general" in tables:
        rest["general"] = general_rows(conf)
        if conf.jitter_list():
            rest["jitter"] = jitter_rows(conf.jitter_list(), conf.d4_default())
    if "sea" in tables:
        rest["sea"] = SEA_ROWS
    if rest:
        models, where = plan_models(conf, data, gaps, rest, cfg, cache)
        rc, fl = run_models(r, conf, data, models, cache)
        recs.update(rc)
        failed.update(fl)
        for t, rows in rest.items():
            built[t] = build_table(t, rows, where, recs, conf.seeds, steps_of_table(t, rows, conf))
    res["tables"] = built
    d4 = conf.d4_default()
    res["jitter_ranges"] = {lv: jitter_level(lv, gaps[d4]["jitter_measured"]) for lv in conf.jitter_list()} \
        if d4 in gaps else {}
    res["failed"] = failed
    res["models"] = recs
    res["headline"] = headline(res)
    res["jitter_note"] = jitter_note(res)
    res["ekf_notes"] = ekf_notes(res)
    res["config_findings"] = config_findings(res)
    res["convergence"] = convergence_note(res)
    res["missing"] = missing_cells(res)
    if res["missing"]:
        res["notes"].append(f"{len(res['missing'])} cells missing: {res['missing'][:6]}")
    out_dir.mkdir(parents=True, exist_ok=True)
    res["plots"] = plot_cdfs(res, recs, out_dir)
    tp = plot_trajectory(res, recs, out_dir)
    if tp:
        res["plots"].append(tp)
    res["steps"] = r.timings
    res["wall_s_data"] = t_data
    res["wall_s_this_invocation"] = time.perf_counter() - t0
    res["wall_s_all_steps"] = sum(v["seconds"] for v in r.timings.values())
    res["machine"] = f"{os.cpu_count()} CPU cores (shared), device {conf.device}"
    res["code_state"] = code_state()
    return res


def parse_args(argv: list[str] | None) -> tuple[PaperConfig, argparse.Namespace]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="tiny runs / renders / training (smoke test, in-process)")
    p.add_argument("--name", default=None, help="output names: benchmarks/out/<name>.json, <name>_plots/, "
                    "<name>_cache/ (default paper, or paper_quick with --quick)")
    p.add_argument("--cache", type=Path, default=None, help="default benchmarks/out/paper_cache[_quick]")
    p.add_argument("--fresh", action="store_true", help="delete the cache first")
    p.add_argument("--turbidity", choices=("clear", "sea"), default=None,
                   help="sea: only the sea table (same as --tables sea); clear: config,general")
    add_config_options(p, PaperConfig())
    a = p.parse_args(argv)
    conf = PaperConfig.quick() if a.quick else PaperConfig.full()
    over = apply_overrides(a, conf)
    if a.turbidity and "tables" not in over:
        conf.tables = "sea" if a.turbidity == "sea" else "config,general"
    if conf.paper_configs and "image_size" not in over:
        conf.image_size = 224
    if conf.seeds < 1:
        raise SystemExit("--seeds must be >= 1")
    a.pitch_given = "pitch" in over
    return conf, a


def kind_config(conf: PaperConfig, kind: str, first: bool, pitch_given: bool) -> PaperConfig:
    """One kind's config: its pitch (aimed None, level ``level_pitch``; ``--pitch`` given wins) and its tables (the
    config and sea tables on the first kind only)."""
    from dataclasses import replace

    pitch = conf.pitch if pitch_given else (None if kind == "aimed" else conf.level_pitch)
    tables = [t for t in conf.table_list() if first or t == "general"]
    return replace(conf, pitch=pitch, runs=kind, tables=",".join(tables))


def main(argv: list[str] | None = None) -> dict:
    conf, a = parse_args(argv)
    out_dir = ROOT / "benchmarks" / "out"
    name = a.name or ("paper_quick" if a.quick else "paper")
    cache = (a.cache or out_dir / f"{name}_cache").resolve()  # the step markers hold absolute paths
    if a.fresh and cache.exists():
        shutil.rmtree(cache)
    cache.mkdir(parents=True, exist_ok=True)
    from nvsaug.files import atomic_write_json

    kinds = conf.run_kinds()
    out: dict = {"config": asdict(conf), "kinds": {}}
    for i, kind in enumerate(kinds):
        ck = kind_config(conf, kind, i == 0, a.pitch_given)
        if not ck.table_list():
            continue
        sub = f"_{kind}"
        print(f"[paper] kind {kind}: pitch {ck.pitch if ck.pitch is not None else 'aimed'}, tables {ck.tables}")
        res = run(ck, cache / kind, out_dir / f"{name}{sub}_plots", a.quick)
        res["kind"] = kind
        atomic_write_json(out_dir / f"{name}{sub}.json", res)  # each kind as soon as it is done
        out["kinds"][kind] = res
        print_tables(res)
        print(f"[{kind}] steps total {res['wall_s_all_steps']:.0f} s (data {res['wall_s_data']:.0f} s; this "
              f"invocation {res['wall_s_this_invocation']:.0f} s) → {out_dir / f'{name}{sub}.json'}")
    if len(out["kinds"]) > 1:
        out["headlines"] = {k: v.get("headline") for k, v in out["kinds"].items()}
        path = atomic_write_json(out_dir / f"{name}.json", out)
        for k, h in out["headlines"].items():
            print(f"• {k}: {h}")
        print(f"→ {path}")
    return out if len(out["kinds"]) != 1 else next(iter(out["kinds"].values()))


if __name__ == "__main__":
    main()
