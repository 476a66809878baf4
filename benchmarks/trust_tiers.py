"""How the per-image ``trust`` predicts a view below 20 dB: the evidence behind the QA report's two tiers.

The QA report flags ``low_trust`` below ``FlagConfig.min_trust`` ("likely below 20 dB") and counts views below
``FlagConfig.unconfirmed_trust`` as unconfirmed, not flagged. This script pools scored views — every moved view of
``benchmarks/field.py`` JSON files (``quality[*].variants[*].at[*].moved_views``: trust and true PSNR) and, with
``--paper NAME``, every rendered D4 set of a ``benchmarks/paper.py`` run (``{NAME}_cache/<kind>/D4*_all``,
scored against true renders) — and prints

* the share below 20 dB per trust bin, pooled (``P(PSNR < 20 | trust)``);
* per case, the share the QA report would flag at each candidate threshold beside the share really below 20 dB,
  and the recall of the bad views;
* per case, at each candidate ``--min-trust`` cut, the share of the kept views that are ≥ 20 dB and the share of
  the ≥ 20 dB views that are kept;
* for the per-image ``floater`` column (QA: ``FlagConfig.max_floater_share``), the share flagged above each
  threshold and how many of those views really are below 20 dB.

Usage: ``python benchmarks/trust_tiers.py [--field benchmarks/out/field.json ...] [--paper paper ...]``;
writes ``benchmarks/out/trust_tiers.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "out"
BINS = (0.0, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 1.0 + 1e-9)
THRESHOLDS = (0.1, 0.15, 0.2, 0.3, 0.5)
KEEP_CUTS = (0.0, 0.1, 0.15, 0.2, 0.3, 0.5)
FLOATER_THRESHOLDS = (0.02, 0.05, 0.1, 0.2)


def field_views(path: Path) -> list[dict]:
    """One entry per (case, variant, snapshot) of a field.json: its moved views' trust and PSNR."""
    d = json.loads(path.read_text())
    runs = []
    for q in d.get("quality", []):
        for variant, v in (q.get("variants") or {}).items():
            for at, a in (v.get("at") or {}).items():
                mv = a.get("moved_views")
                if mv:
                    runs.append({"case": q["case"], "run": f"{path.name}:{variant}@{at}", "variant": variant,
                                 "at": at, "trust": [x["trust"] for x in mv], "psnr": [x["psnr"] for x in mv],
                                 "floater": [x.get("floater", float("nan")) for x in mv], "views": mv})
    return runs


def paper_views(name: str) -> list[dict]:
    """Trust, floater share and true PSNR of every rendered D4 set (all renders, trusted or not) of the paper run
    ``name``: one entry per kind of run and set (``{name}_cache/<kind>/<set>_all``)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import paper
    from nvsaug.dataset import read_poses_csv

    out = []
    for kind in paper.KINDS:
        res_path = OUT / f"{name}_{kind}.json"
        cache = OUT / f"{name}_cache" / kind
        if not cache.is_dir():
            continue
        # the runs' camera size (the run's JSON once it has finished; the defaults while it runs)
        conf = json.loads(res_path.read_text())["config"] if res_path.is_file() else asdict(paper.PaperConfig())
        for src in sorted(cache.glob("D4*_all")):
            if src.name.startswith("D4deg"):
                continue  # the same views degraded: not another render
            saved = paper.read_json(cache / f"fidelity_{src.name[:-4]}.json") or {}
            views = (saved.get("fidelity") or {}).get("views")
            _, extra = read_poses_csv(src / "poses.csv", keep_extra=True)
            if views:
                psnr = np.asarray(views["psnr"], float)
            else:
                psnr, extra = paper.rendered_psnr(src, conf["width"], conf["height"], "clear")
            out.append({"case": f"paper:{kind}", "run": f"{name}/{kind}/{src.name}",
                        "trust": [float(t) for t in extra["trust"]],
                        "floater": [float(x) for x in extra.get("floater", [float("nan")] * len(psnr))],
                        "psnr": [float(x) for x in psnr]})
    return out


def keep_table(runs: list[dict]) -> dict:
    """Per case, at each candidate cut: the share of kept views ≥ 20 dB (precision) and of the ≥ 20 dB views kept
    (recall), both pooled over the case's sets."""
    cases: dict[str, list[dict]] = {}
    for r in runs:
        cases.setdefault(r["case"], []).append(r)
    out = {}
    print("\nkeeping trust ≥ cut: share of kept views ≥ 20 dB (precision) / share of the ≥ 20 dB views kept (recall)\n")
    print("| case | views | ≥ 20 dB | " + " | ".join(f"cut {t}" for t in KEEP_CUTS) + " |")
    print("|---|---|---|" + "---|" * len(KEEP_CUTS))
    for c, rs in cases.items():
        T = np.concatenate([r["trust"] for r in rs])
        good = np.concatenate([r["psnr"] for r in rs]) >= 20.0
        cells = {}
        for t in KEEP_CUTS:
            kept = T >= t
            cells[str(t)] = {"precision": float(good[kept].mean()) if kept.any() else None,
                             "recall": float(kept[good].mean()) if good.any() else None, "kept": int(kept.sum())}
        out[c] = {"views": int(len(T)), "good": float(good.mean()), "at": cells}
        print(f"| {c} | {len(T)} | {100 * good.mean():.1f} % | " + " | ".join(
            (f"{100 * v['precision']:.0f} / " if v["precision"] is not None else "– / ") +
            (f"{100 * v['recall']:.0f} %" if v["recall"] is not None else "–") for v in cells.values()) + " |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--field", nargs="*", default=[])
    ap.add_argument("--paper", nargs="*", default=[])
    args = ap.parse_args()
    from nvsaug.files import atomic_write_text
    from nvsaug.qa.config import FlagConfig

    fc = FlagConfig()

    runs, seen = [], set()
    for f in args.field:
        for r in field_views(Path(f)):
            key = (r["case"], tuple(np.round(r["psnr"], 4)))
            if key not in seen:                        # the same field scored again in a later JSON
                seen.add(key)
                runs.append(r)
    runs += [v for n in args.paper for v in paper_views(n)]
    T = np.concatenate([r["trust"] for r in runs])
    P = np.concatenate([r["psnr"] for r in runs])
    bins = []
    print(f"{len(runs)} scored sets, {len(T)} views; QA: low_trust < {fc.min_trust}, "
          f"unconfirmed < {fc.unconfirmed_trust}\n\n| trust | views | < 20 dB | PSNR median | worst |\n|---|---|---|---|---|")
    for a, b in zip(BINS[:-1], BINS[1:]):
        m = (T >= a) & (T < b)
        if m.any():
            bins.append({"from": a, "to": min(b, 1.0), "views": int(m.sum()), "below_20": float((P[m] < 20).mean()),
                         "psnr_median": float(np.median(P[m])), "psnr_min": float(P[m].min())})
            print(f"| {a:.2f}–{min(b, 1.0):.2f} | {m.sum()} | {100 * bins[-1]['below_20']:.0f} % | "
                  f"{bins[-1]['psnr_median']:.1f} | {bins[-1]['psnr_min']:.1f} |")
    cases = {}
    for r in runs:
        cases.setdefault(r["case"], []).append(r)
    print("\nper case (mean over its scored sets): flagged share at each threshold / share really < 20 dB\n")
    print("| case | sets | < 20 dB | " + " | ".join(f"trust < {t}" for t in THRESHOLDS) + " |")
    print("|---|---|---|" + "---|" * len(THRESHOLDS))
    per_case = {}
    for c, rs in cases.items():
        sets = [(np.asarray(r["trust"]), np.asarray(r["psnr"]) < 20) for r in rs]   # (trust, bad) per scored set
        bad = float(np.mean([b.mean() for _, b in sets]))
        cells = {}
        for t in THRESHOLDS:
            flag = float(np.mean([(tr < t).mean() for tr, _ in sets]))
            rec = [float(((tr < t) & b).sum() / b.sum()) for tr, b in sets if b.any()]
            cells[str(t)] = {"flagged": flag, "recall_bad": float(np.mean(rec)) if rec else None}
        per_case[c] = {"sets": len(rs), "below_20": bad, "at": cells}
        print(f"| {c} | {len(rs)} | {100 * bad:.1f} % | " + " | ".join(
            f"{100 * cells[str(t)]['flagged']:.1f} %" + (f" (recall {cells[str(t)]['recall_bad']:.2f})"
                                                         if cells[str(t)]["recall_bad"] is not None else "")
            for t in THRESHOLDS) + " |")
    F = np.concatenate([r["floater"] for r in runs])
    fin = np.isfinite(F)
    floaters = []
    print(f"\nthe floater column (near AND unconfirmed; QA: floaters > {fc.max_floater_share}), "
          f"{fin.sum()} views with it\n\n| floater > | flagged | of them < 20 dB | of them trust < "
          f"{fc.min_trust} |\n|---|---|---|---|")
    for t in FLOATER_THRESHOLDS:
        m = fin & (F > t)
        floaters.append({"above": t, "flagged": float(m.sum() / max(fin.sum(), 1)), "views": int(m.sum()),
                         "below_20": float((P[m] < 20).mean()) if m.any() else None,
                         "low_trust": int((m & (T < fc.min_trust)).sum())})
        print(f"| {t} | {m.sum()} ({100 * floaters[-1]['flagged']:.1f} %) | "
              + (f"{100 * floaters[-1]['below_20']:.0f} %" if m.any() else "–") + f" | {floaters[-1]['low_trust']} |")
    keep = keep_table(runs)
    OUT.mkdir(parents=True, exist_ok=True)
    atomic_write_text(OUT / "trust_tiers.json", json.dumps(
        {"bins": bins, "cases": per_case, "floaters": floaters, "keep_cuts": keep, "runs": [r["run"] for r in runs],
         "min_trust": fc.min_trust, "unconfirmed_trust": fc.unconfirmed_trust}, indent=1))


if __name__ == "__main__":
    main()
