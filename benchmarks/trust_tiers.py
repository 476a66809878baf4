"""How the per-image ``trust`` predicts a view below 20 dB: the evidence behind the QA report's two tiers.

The QA report flags ``low_trust`` below ``FlagConfig.min_trust`` ("likely below 20 dB") and counts views below
``FlagConfig.unconfirmed_trust`` as unconfirmed, not flagged. This script pools scored views — every moved view of
``benchmarks/field.py`` JSON files (``quality[*].variants[*].at[*].moved_views``: trust and true PSNR) and, with
``--paper NAME``, every D4 render of a ``benchmarks/paper.py`` run (``{NAME}_cache/D4_all``, scored against true
renders) — and prints

* the share below 20 dB per trust bin, pooled (``P(PSNR < 20 | trust)``);
* per case, the share the QA report would flag at each candidate threshold beside the share really below 20 dB,
  and the recall of the bad views;
* for the per-image ``floater`` column (QA: ``FlagConfig.max_floater_share``), the share flagged above each
  threshold and how many of those views really are below 20 dB.

Usage: ``python benchmarks/trust_tiers.py [--field benchmarks/out/field.json ...] [--paper paper_s16 ...]``;
writes ``benchmarks/out/trust_tiers.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "out"
BINS = (0.0, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 1.0 + 1e-9)
THRESHOLDS = (0.1, 0.15, 0.2, 0.3, 0.5)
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
                    runs.append({"case": q["case"], "run": f"{path.name}:{variant}@{at}",
                                 "trust": [x["trust"] for x in mv], "psnr": [x["psnr"] for x in mv],
                                 "floater": [x.get("floater", float("nan")) for x in mv]})
    return runs


def paper_views(name: str) -> dict:
    """Trust, floater share and true PSNR of every D4 render of the paper run ``name`` (all, trusted or not)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import paper

    conf = json.loads((OUT / f"{name}.json").read_text())["config"]
    psnr, extra = paper.rendered_psnr(OUT / f"{name}_cache" / "D4_all", conf["width"], conf["height"],
                                      paper.RUNS[paper.RENDERED["D4"]][2])
    return {"case": f"paper:{name}", "run": name, "trust": [float(t) for t in extra["trust"]],
            "floater": [float(x) for x in extra.get("floater", [float("nan")] * len(psnr))],
            "psnr": psnr.tolist()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--field", nargs="*", default=[str(OUT / "field.json")])
    ap.add_argument("--paper", nargs="*", default=[])
    args = ap.parse_args()
    from nvsaug.dataset import atomic_write_text
    from nvsaug.qa.config import FlagConfig

    fc = FlagConfig()

    runs, seen = [], set()
    for f in args.field:
        for r in field_views(Path(f)):
            key = (r["case"], tuple(np.round(r["psnr"], 4)))
            if key not in seen:                        # the same field scored again in a later JSON
                seen.add(key)
                runs.append(r)
    runs += [paper_views(n) for n in args.paper]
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
    OUT.mkdir(parents=True, exist_ok=True)
    atomic_write_text(OUT / "trust_tiers.json", json.dumps(
        {"bins": bins, "cases": per_case, "floaters": floaters, "runs": [r["run"] for r in runs],
         "min_trust": fc.min_trust, "unconfirmed_trust": fc.unconfirmed_trust}, indent=1))


if __name__ == "__main__":
    main()
