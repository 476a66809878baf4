"""Many mapper tries, one verdict: retry a model that fails recon's checks, and name the likely cause.

A try maps the run with mapper seed ``seed + k`` (features and matches are reused) and runs the checks: a model at
all, one model, the registered share, the focal check, the reprojection error, the alignment and the agreement with
the vehicle's track (:func:`nvsaug.recon.align.track_agreement`). The first try that passes every check is kept; no
criterion uses the truth. Every try is reported (``report.json`` ``tries``).

When every try fails, :func:`verdict` names the likely cause from what the tries measured:

- ``few_matches``: no model, or too small a share registered (too few verified matches in haze or low texture);
- ``wrong_calibration``: at least two tries fail the focal check and a free focal length moves to the same value in
  each (its ratio to the given one agrees within ``agree``, 5 %) with a clear gain: a wrong fx is a property of the
  camera, so every model finds it again; the estimate ``fx_given · ratio`` is given;
- ``distorted_model``: the focal check fails with ratios that disagree between tries (a weak model lets the focal
  length drift where each mapper seed takes it), the model disagrees with the track, or it splits;
- ``reprojection``: a high reprojection error alone (wrong intrinsics or distortion).
One try that fails the focal check cannot tell a wrong calibration from a weak model (their gains overlap,
6.1 % and 9.4 % on the runs measured): the verdict says so and asks for more tries.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

#: cause of one failed check → the verdict it points to (before the focal tries are compared)
CAUSES = {"few_matches": "few_matches", "split": "distorted_model", "track": "distorted_model",
          "focal": "focal", "reprojection": "reprojection", "other": "other"}
ADVICE = {
    "few_matches": "too few verified matches: try --enhance clahe, --matcher exhaustive, a larger --overlap",
    "wrong_calibration": "the camera's calibration is wrong: fix fx, fy, cx, cy in dataset.json (or rerun with "
                         "--intrinsics auto)",
    "distorted_model": "the models are distorted (weak geometry): add --use-priors, more overlap, or more tries "
                       "(--max-tries)",
    "ambiguous_focal": "one try cannot tell a wrong calibration from a weak model: rerun with --max-tries 3 or more",
    "reprojection": "high reprojection error: check the distortion and intrinsics in dataset.json",
    "other": "see the message above",
}


def verdict(tries: list[dict], agree: float = 0.05, min_gain: float = 0.03) -> dict:
    """``{"cause", "advice", "numbers"}`` of a list of failed tries (module doc)."""
    causes = [CAUSES.get(t["cause"], "other") for t in tries]
    focal = [t["numbers"] for t in tries if t["cause"] == "focal"]
    ratios = [f["ratio"] for f in focal]
    numbers = {"tries": len(tries), "causes": [t["cause"] for t in tries]}
    if ratios:
        numbers |= {"focal_ratios": [round(r, 4) for r in ratios],
                    "focal_gains": [round(f["reproj_gain"], 4) for f in focal]}
    if len(focal) >= 2:
        spread = max(ratios) / min(ratios) - 1.0
        numbers["focal_ratio_spread"] = round(spread, 4)
        consistent = spread <= agree and min(f["reproj_gain"] for f in focal) >= min_gain
        cause = "wrong_calibration" if consistent else "distorted_model"
        if consistent:
            numbers["fx_estimate_ratio"] = round(float(np.median(ratios)), 4)
    elif focal and causes.count("focal") == len(causes):
        cause = "ambiguous_focal"
    else:
        # the most frequent cause; a focal failure among others counts as a weak model
        counted = ["distorted_model" if c == "focal" else c for c in causes]
        cause = max(dict.fromkeys(counted), key=counted.count)
    return {"cause": cause, "advice": ADVICE[cause], "numbers": numbers}


def run_tries(attempt: Callable[[int], object], max_tries: int, budget_s: float | None, seed: int,
              describe: Callable[[object], dict], error_type: type) -> tuple[object, list[dict]]:
    """Call ``attempt(k)`` for k = 0, 1, … until one returns without ``error_type`` (a ReconError with ``cause`` and
    ``numbers``), at most ``max_tries`` times and, after the first, while less than ``budget_s`` has passed.
    Returns ``(result, tries)``; raises ``error_type`` with the last message and the verdict when all fail."""
    tries: list[dict] = []
    t0 = time.perf_counter()
    last = None
    for k in range(max_tries):
        if k and budget_s is not None and time.perf_counter() - t0 > budget_s:
            break
        ts = time.perf_counter()
        try:
            result = attempt(k)
        except error_type as e:
            last = e
            tries.append({"try": k, "seed": seed + k, "passed": False, "cause": e.cause, "numbers": e.numbers,
                          "message": str(e)[:300], "seconds": round(time.perf_counter() - ts, 2)})
            continue
        tries.append({"try": k, "seed": seed + k, "passed": True, **describe(result),
                      "seconds": round(time.perf_counter() - ts, 2)})
        return result, tries
    v = verdict(tries)
    summary = (f"{len(tries)} mapper tr{'y' if len(tries) == 1 else 'ies'} (seeds {seed}–{seed + len(tries) - 1}) "
               f"failed: {', '.join(t['cause'] for t in tries)}; likely cause: {v['cause'].replace('_', ' ')} "
               f"({v['advice']})")
    err = error_type(f"{last} [{summary}]", v["cause"], {**last.numbers, "verdict": v, "tries": tries})
    raise err from None
