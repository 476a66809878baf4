"""Which trust parameters make one cut mean one quality: a grid over ``r`` (``TrustConfig.max_distance_ratio``) and
``u_half`` (``TrustConfig.unsupported_half``), scored on views whose true PSNR is known.

Sources of scored views:

* ``--field FILE``: a ``benchmarks/field.py`` JSON whose moved views carry ``trust_grid`` (field.py computes it for
  every view it scores: :func:`grid_trust`), one case per (case, field seed);
* ``--paper NAME``: every planned render of a ``benchmarks/paper.py`` run's default D4 (``{NAME}_cache/<kind>/
  D4f12_all``), rescored here from its saved depth and accumulation maps with the field it was rendered from, its
  true PSNR from the run's ``fidelity_D4f12.json``. The default configuration reproduces the ``trust`` column.

For every configuration and case it prints the precision (share of kept views ≥ 20 dB) and recall (share of the
≥ 20 dB views kept) of ``trust ≥ 0.5``, then the configurations that hold ≥ 95 % precision and ≥ 75 % recall on
every case of the ``--fit`` sources, scored on the other sources (held out).

Usage: ``python benchmarks/trust_grid.py --field benchmarks/out/field.json --paper full38 [--fit field]``;
writes ``benchmarks/out/trust_grid.json`` (with every scored case: ``--cases-from`` reads them back).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np

OUT = Path(__file__).resolve().parent / "out"
R_GRID = (1.5, 1.75, 2.0, 2.5, 3.0, 4.0, 6.0, 10.0)
U_GRID = (0.2, 0.3)
CUT = 0.5
DEFAULT_KEY = "default"


def grid_key(r: float, u: float) -> str:
    return f"r{r:g}_u{u:g}"


def grid_trust(views, T_wc: np.ndarray, camera, out) -> dict[str, float]:
    """``trust`` of one render under every (r, u_half) of the grid (r fixed, whatever the field's lamp share), the
    other trust parameters as ``views.conf``, and under ``views.conf`` itself (``DEFAULT_KEY``: the nearness limit
    that follows the lamp share, :func:`nvsaug.render.trust.nearness_limit`)."""
    from nvsaug.render.trust import trust_score, view_trust

    res = {DEFAULT_KEY: view_trust(views, T_wc, camera, out)["trust"]}
    for r in R_GRID:
        v = copy.copy(views)
        v.conf = replace(views.conf, max_distance_ratio=r, lit_share=0.0)     # lit_share 0: every field at r
        s = view_trust(v, T_wc, camera, out)
        for u in U_GRID:
            res[grid_key(r, u)] = trust_score(s["unsupported"], s["observed"], replace(v.conf, unsupported_half=u))
    return res


def field_cases(path: Path) -> list[dict]:
    """One case per (field.py case, variant, snapshot, field seed) whose moved views carry ``trust_grid``."""
    from trust_tiers import field_views

    cases = []
    for r in field_views(path):
        mv = [x for x in r["views"] if "trust_grid" in x]
        if mv:
            cases.append({"case": f"{r['case']}:{r['variant']}@{r['at']}", "source": "field",
                          "psnr": [x["psnr"] for x in mv], "trust": [x["trust"] for x in mv],
                          "grid": {k: [x["trust_grid"][k] for x in mv] for k in mv[0]["trust_grid"]}})
    return cases


def _saved_out(src: Path, name: str) -> SimpleNamespace:
    import cv2

    stem = Path(name).with_suffix(".png").name
    depth = cv2.imread(str(src / "depth" / stem), cv2.IMREAD_UNCHANGED).astype(np.float32) / 1000.0
    acc = cv2.imread(str(src / "accumulation" / stem), cv2.IMREAD_UNCHANGED).astype(np.float32) / 255.0
    return SimpleNamespace(depth=depth, accumulation=acc)


def paper_cases(name: str, cache: Path | None = None) -> list[dict]:
    """The default D4 of each kind of the paper run ``name``, rescored on the grid (module doc)."""
    from nvsaug.dataset import read_dataset, read_poses_csv
    from nvsaug.render.api import load_field

    from rich.progress import track

    cases = []
    root = cache or OUT / f"{name}_cache"
    for kind_dir in sorted(p for p in root.iterdir() if (p / "D4f12_all" / "poses.csv").is_file()):
        src = kind_dir / "D4f12_all"
        fid = json.loads((kind_dir / "fidelity_D4f12.json").read_text())["fidelity"]["views"]
        r = load_field(kind_dir / "field_D12", device="cpu")
        views = r.training_views()
        ds = read_dataset(src)
        poses, extra = read_poses_csv(src / "poses.csv", keep_extra=True)
        grid: dict[str, list[float]] = {}
        for name_, T in track(list(zip(poses.images, poses.matrices())), description=f"{kind_dir.name} D4"):
            for k, t in grid_trust(views, T, ds.meta.camera, _saved_out(src, name_)).items():
                grid.setdefault(k, []).append(t)
        cases.append({"case": f"paper:{kind_dir.name}", "source": "paper", "psnr": fid["psnr"],
                      "trust": [float(t) for t in extra["trust"]], "grid": grid})
    return cases


def precision_recall(trust, psnr, cut: float = CUT) -> tuple[float | None, float | None, int]:
    t, good = np.asarray(trust, float), np.asarray(psnr, float) >= 20.0
    kept = t >= cut
    prec = float(good[kept].mean()) if kept.any() else None
    rec = float(kept[good].mean()) if good.any() else None
    return prec, rec, int(kept.sum())


def meets(pr: tuple, min_precision: float = 0.95, min_recall: float = 0.75) -> bool:
    p, r, _ = pr
    return (p is None or p >= min_precision) and (r is None or r >= min_recall)


def table(cases: list[dict]) -> dict:
    keys = list(dict.fromkeys(k for c in cases for k in c["grid"]))      # a case scored before a key lacks it
    res = {k: {c["case"]: precision_recall(c["grid"][k], c["psnr"]) for c in cases if k in c["grid"]} for k in keys}
    print("\ntrust ≥ 0.5: precision / recall (%) per case\n")
    print("| config | " + " | ".join(c["case"] for c in cases) + " |")
    print("|---|" + "---|" * len(cases))
    for k, row in res.items():
        print(f"| {k} | " + " | ".join(
            ("–" if p is None else f"{100 * p:.0f}") + " / " + ("–" if r is None else f"{100 * r:.0f}")
            for p, r, _ in (row.get(c["case"], (None, None, 0)) for c in cases)) + " |")
    return res


def tiers(cases: list[dict], key: str) -> dict:
    """Pooled over ``cases`` under configuration ``key``: the share below 20 dB per trust bin, and per candidate flag
    threshold (the QA report's ``FlagConfig.min_trust``) the share flagged and the share of the bad views flagged."""
    t = np.concatenate([np.asarray(c["grid"][key], float) for c in cases])
    bad = np.concatenate([np.asarray(c["psnr"], float) for c in cases]) < 20.0
    edges = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.7, 1.0 + 1e-9)
    bins = [{"bin": f"{a:g}–{b:g}", "n": int(((t >= a) & (t < b)).sum()),
             "below_20": float(bad[(t >= a) & (t < b)].mean()) if ((t >= a) & (t < b)).any() else None}
            for a, b in zip(edges[:-1], edges[1:])]
    flags = [{"threshold": th, "flagged": float((t < th).mean()), "bad_flagged": float((t < th)[bad].mean())
              if bad.any() else None, "flagged_bad": float(bad[t < th].mean()) if (t < th).any() else None}
             for th in (0.1, 0.15, 0.2, 0.25, 0.3, 0.4)]
    print(f"\n{key}, pooled over {len(t)} views ({int(bad.sum())} below 20 dB): share below 20 dB per trust bin")
    print(" | ".join(f"{b['bin']}: {b['n']} / " + ("–" if b["below_20"] is None else f"{100 * b['below_20']:.0f} %")
                     for b in bins))
    def pct(x):
        return "–" if x is None else f"{100 * x:.0f} %"

    print("flag below: " + " | ".join(f"{f['threshold']:g}: {pct(f['flagged'])} flagged, {pct(f['flagged_bad'])} "
                                     f"of them bad, {pct(f['bad_flagged'])} of the bad" for f in flags))
    return {"bins": bins, "flags": flags}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--field", nargs="*", type=Path, default=[])
    ap.add_argument("--paper", nargs="*", default=[])
    ap.add_argument("--paper-cache", type=Path, default=None, help="the paper run's cache (default out/NAME_cache)")
    ap.add_argument("--cases-from", nargs="*", type=Path, default=[],
                    help="the scored cases of an earlier trust_grid.json (a paper run's rescoring is minutes)")
    ap.add_argument("--out", type=Path, default=OUT / "trust_grid.json")
    ap.add_argument("--fit", choices=("field", "paper"), default="field",
                    help="the sources the configuration is chosen on; the others are held out")
    a = ap.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from nvsaug.files import atomic_write_json

    cases = list({c["case"]: c for f in a.field for c in field_cases(f)}.values())  # field.py merges into its JSON
    cases += [c for n in a.paper for c in paper_cases(n, a.paper_cache)]
    cases += [c for f in a.cases_from for c in json.loads(f.read_text())["cases"]]
    if not cases:
        raise SystemExit("no scored views with a trust grid (--field FILE from field.py, or --paper NAME)")
    from nvsaug.render.trust import TrustConfig

    default = (DEFAULT_KEY if all(DEFAULT_KEY in c["grid"] for c in cases)   # cases scored before it: fixed r
               else grid_key(TrustConfig().max_distance_ratio, TrustConfig().unsupported_half))
    for c in cases:
        base = np.asarray(c["grid"].get(default, []), float)
        if len(base) and c["source"] == "paper":
            print(f"{c['case']}: the default configuration reproduces trust within "
                  f"{np.max(np.abs(base - np.asarray(c['trust']))):.2e}")
    res = table(cases)
    fit = {k: all(meets(pr) for case, pr in row.items() if next(c for c in cases if c["case"] == case)["source"]
                  == a.fit) for k, row in res.items()}
    held = {k: all(meets(pr) for case, pr in row.items() if next(c for c in cases if c["case"] == case)["source"]
                   != a.fit) for k, row in res.items()}
    print(f"\nconfigurations meeting ≥ 95 % / ≥ 75 % on every {a.fit} case: "
          f"{[k for k, v in fit.items() if v] or 'none'}; of them, also on the held-out cases: "
          f"{[k for k, v in fit.items() if v and held[k]] or 'none'}")
    chosen = [k for k, v in fit.items() if v and held[k]]
    pooled = {k: tiers([c for c in cases if k in c["grid"]], k) for k in [default] + chosen}
    path = atomic_write_json(a.out, {"cases": cases,
                                                        "at_cut": CUT, "table": res, "fit_on": a.fit,
                                                        "meets_fit": fit, "meets_held_out": held,
                                                        "pooled": pooled})
    print(f"→ {path}")


if __name__ == "__main__":
    main()
