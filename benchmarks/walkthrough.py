"""The README's walk-through, command by command on a synthetic ROS1 bag, run twice: the second run must skip.

Steps (each one ``nvsaug`` command, as a user types it): ``synth basin --format ros1`` (the mapping run D1 and a
test run D3 at another depth) → ``ingest`` → ``recon`` → ``train-field`` → ``render-views`` → ``degrade`` →
``qa`` → ``merge`` → ``train-pose`` → ``eval-pose`` → ``fuse``. Sizes are small (``--scale`` multiplies the run
length, field steps, views and epochs), so the first pass takes minutes on 2 cores; the second pass, with unchanged
inputs, finds every stage's marker and should take seconds (mostly interpreter start-up).

Usage: ``python benchmarks/walkthrough.py [--out DIR] [--scale 1]``; prints the per-step seconds of both passes
and writes ``benchmarks/out/walkthrough.json``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

OUT = Path(__file__).resolve().parent / "out"


def commands(w: Path, scale: float) -> list[tuple[str, list[str]]]:
    """(step, argv after ``nvsaug``) of the walk-through in folder ``w``."""
    s = lambda x: str(max(1, int(round(x * scale))))  # noqa: E731
    return [
        ("synth D1 (bag)", ["synth", "basin", "--out", w / "run_D1", "--format", "ros1", "--seconds", s(20),
                            "--depth=-1.5", "--seed", "1"]),
        ("synth D3 (bag)", ["synth", "basin", "--out", w / "run_D3", "--format", "ros1", "--seconds", s(8),
                            "--depth=-2.5", "--seed", "3"]),
        ("ingest D1", ["ingest", w / "run_D1", "--out", w / "D1", "--rate", "5"]),
        ("ingest D3", ["ingest", w / "run_D3", "--out", w / "D3", "--rate", "5"]),
        ("recon", ["recon", w / "D1", "--out", w / "RECON"]),
        ("train-field", ["train-field", w / "RECON", "--out", w / "FIELD", "--iters", s(300), "--quiet"]),
        ("render-views", ["render-views", "--field", w / "FIELD", "--from", w / "RECON" / "dataset", "--points",
                          w / "RECON" / "points3D.ply", "--depth-offsets=0.5,1", "--standoff-offsets=-0.5,0,0.5",
                          "--count", s(24), "--max-planned", s(72), "--min-trust", "0.5", "--width", "96",
                          "--height", "96", "--out", w / "D4"]),
        ("degrade", ["degrade", w / "D4", "--match", w / "D1", "--out", w / "D4m", "--size", "96"]),
        ("qa", ["qa", w / "D1", w / "D4m", "--recon", w / "RECON", "--field", w / "FIELD", "--out", w / "QA"]),
        ("merge", ["merge", w / "D1", w / "D4m", "--out", w / "TRAIN", "--splits", "random"]),
        ("train-pose", ["train-pose", "--train", f"{w / 'TRAIN'}:train", "--val", f"{w / 'TRAIN'}:val", "--config",
                        "C6", "--backbone", "resnet18", "--image-size", "64", "--epochs", s(3), "--out",
                        w / "MODEL"]),
        ("eval-pose", ["eval-pose", w / "MODEL", w / "D3", "--out", w / "EVAL"]),
        ("fuse", ["fuse", w / "MODEL", w / "D3", "--out", w / "FUSED", "--mc-samples", "10"]),
    ]


def run_pass(cmds: list[tuple[str, list]], log: Path) -> dict[str, float]:
    """Seconds per step; stops with the step's output tail when one fails."""
    times = {}
    with log.open("a") as fh:
        for step, argv in cmds:
            t0 = time.perf_counter()
            p = subprocess.run([sys.executable, "-m", "nvsaug.cli", *map(str, argv)], stdout=fh,
                               stderr=subprocess.STDOUT)
            times[step] = time.perf_counter() - t0
            print(f"  {step:16s} {times[step]:7.1f} s", flush=True)
            if p.returncode != 0:
                raise SystemExit(f"{step} failed (exit {p.returncode}); see {log}")
    return times


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT / "walkthrough_run", help="work folder (reused: delete it "
                    "for a first pass from scratch)")
    ap.add_argument("--scale", type=float, default=1.0, help="run length, field steps, views and epochs × this")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    cmds = commands(a.out.resolve(), a.scale)
    log = a.out / "walkthrough.log"
    res: dict = {"scale": a.scale, "passes": []}
    for k in (1, 2):
        print(f"[walkthrough] pass {k}")
        res["passes"].append(run_pass(cmds, log))
    res["total_s"] = [sum(p.values()) for p in res["passes"]]
    print(f"[walkthrough] first pass {res['total_s'][0]:.0f} s, second pass {res['total_s'][1]:.1f} s")
    OUT.mkdir(exist_ok=True)
    (OUT / "walkthrough.json").write_text(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    main()
