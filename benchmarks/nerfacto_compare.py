"""Side-by-side benchmark: nerfstudio's nerfacto on the CPU vs our field, same data, same views, same truth.

What it measures
    For each case (``basin``, ``fox``: the data, held-out frames and truth of ``benchmarks/field.py``) nerfacto
    (nerfstudio 1.1.5, ``--machine.device-type cpu --pipeline.model.implementation torch``) is trained on the
    training frames of our trained field for ``--minutes`` of wall time, then it renders ``--eval-views``
    held-out poses at ``--eval-width``; PSNR/SSIM are field.py's ``_psnr``/``_ssim`` against field.py's truth.
    Our already-trained fields (``benchmarks/out/field_cache/{basin,fox}_field``: ``field.pt`` = full training
    time, ``snapshots/min_*.pt`` = half) are rendered on the same views at the same size (and at field.py's own
    eval width, for comparison with ``field.json``); a mean-colour row gives the floor. Columns: tool, case,
    training minutes, iterations, PSNR, SSIM, render rays/s.

    * basin: training frames of ``basin_field/config.json`` from the cached RECON
      (``field_cache/basin_clear_20s_recon``); truth = noise-free renders at the true poses mapped into the RECON
      frame (field.py ``basin_case``: similarity fitted to all camera centres).
    * fox: ``field_cache/fox_ds`` (imported from ``shared/data/fox/transforms.json``) at the training size of
      ``fox_field`` (1/4 → 270x480); truth = held-out real images, INTER_AREA-resized to the eval size.

    Both tools see the same frame: the nerfstudio ``transforms.json`` (training frames only, images at the train
    size, OPENCV intrinsics of the train camera, OpenGL camera-to-world as ``nvsaug.exports.export_transforms``)
    holds our poses in our field's normalised frame ``x_n = (x − centre) / scale`` (its scene box → [−1, 1]³,
    the cube nerfacto's scene contraction leaves linear); nerfstudio's orientation, centring and auto-scaling
    are off, so held-out poses map by the same similarity. Intrinsics get +0.5 on cx, cy (nerfstudio puts pixel
    centres at i + 0.5; nvsaug at i). nerfacto's camera-pose optimiser is off (our field keeps poses fixed).
    nerfacto's clock starts when its training loop starts (data loading / model setup excluded, as for our
    field); a checkpoint is written after every step and the process is killed at the deadline, so the last
    complete checkpoint is at most one step (17–40 s here) old.

Usage (nerfstudio is installed ONLY by this benchmark, in its own venv outside the repo; it is no dependency
of nvsaug)::

    .venv/bin/python benchmarks/nerfacto_compare.py --setup          # once: venv + patches (~3 min, 3.8 GB)
    .venv/bin/python benchmarks/nerfacto_compare.py --cases basin,fox --minutes 10
    .venv/bin/python benchmarks/nerfacto_compare.py --cases fox --minutes 1 --eval-views 1   # smoke run (~5 min)
    .venv/bin/python benchmarks/nerfacto_compare.py --cases fox --render-only   # re-render the last nerfacto run

Time: per case ``--minutes`` of training + ~15 s setup + nerfacto rendering at 250–1000 rays/s (fox 160x284 =
45 k rays/view, basin 160x120 = 19 k) — the full default run takes roughly 35–45 min on 2 cores. Each nerfacto
checkpoint is ~240 MB (the last two are kept per case). Our field is rendered by the working tree's
``nvsaug.render``: keep the tree unchanged while comparing runs.

``--setup`` needs the network (PyPI); a benchmark run needs none. The venv is ``~/.cache/nvsaug/nerfstudio-venv``
(``$NVSAUG_NERFSTUDIO_VENV``); nerfacto's data, runs and renders go to ``~/.cache/nvsaug/nerfacto-work``
(``--work``), outside the repo. Needs the fields of a previous ``benchmarks/field.py`` run. Prints a table and
writes ``benchmarks/out/nerfacto_compare.json``.
"""

from __future__ import annotations

import argparse
import glob
import importlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))
fb = importlib.import_module("field")   # benchmarks/field.py: same data, truth and metrics

OUT = fb.OUT
CACHE = fb.CACHE
WORKER = BENCH / "nerfacto_worker.py"
VENV = Path(os.environ.get("NVSAUG_NERFSTUDIO_VENV", "~/.cache/nvsaug/nerfstudio-venv")).expanduser()
WORK = Path("~/.cache/nvsaug/nerfacto-work").expanduser()
STAMP = VENV / "nvsaug-setup.json"
TORCH_HOME = VENV / "torch_home"
CASES = ["basin", "fox"]
# torch 2.13.0 CPU + torchvision 0.28.0 (the torchvision of torch 2.13; a CUDA build: its C++ ops do not load,
# hence the guard); tyro pinned to the 0.8 line nerfstudio 1.1.5 was released against.
PINS = {"torch": "2.13.0+cpu", "torchvision": "0.28.0", "nerfstudio": "1.1.5", "tyro": "0.8.14"}
TORCH_CPU_INDEX = "https://download.pytorch.org/whl/cpu"


# ----------------------------------------------------------------------------------------------------------
# setup (the only step that uses the network)
# ----------------------------------------------------------------------------------------------------------


def _vpy() -> Path:
    return VENV / "bin" / "python"


def worker_env(threads: int) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV"))}
    env.update({
        "TORCH_HOME": str(TORCH_HOME),                # dummy AlexNet for nerfacto's LPIPS
        "TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD": "1",      # nerfstudio checkpoints hold more than tensors
        "NVSAUG_THREADS": str(threads), "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads),
        "CUDA_VISIBLE_DEVICES": "", "MPLBACKEND": "Agg", "PYTHONNOUSERSITE": "1",
        "WANDB_MODE": "disabled", "HF_HUB_OFFLINE": "1", "PYTHONUNBUFFERED": "1",
        "PATH": f"{VENV / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}", "VIRTUAL_ENV": str(VENV),
    })
    return env


def _worker(args: list[str], threads: int = 2, check: bool = True, **kw) -> dict | None:
    """Run a worker subcommand in the nerfstudio venv; its ``RESULT {json}`` line, or None."""
    p = subprocess.run([str(_vpy()), str(WORKER), *args], check=False, env=worker_env(threads), text=True,
                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, **kw)
    res = None
    for line in p.stdout.splitlines():
        if line.startswith("RESULT "):
            res = json.loads(line[7:])
    if check and p.returncode != 0:
        raise RuntimeError(f"worker {args[0]} failed (rc {p.returncode}):\n{p.stdout[-4000:]}")
    return res


def _local_torch_wheel() -> str | None:
    """A torch==2.13.0+cpu wheel in pip's find-links folders (this machine keeps it on disk), if any."""
    dirs = [d for d in (os.environ.get("PIP_FIND_LINKS") or "").split() if d]
    try:
        cfg = subprocess.run([sys.executable, "-m", "pip", "config", "list"], check=False, text=True,
                             capture_output=True).stdout
        for line in cfg.splitlines():
            if "find-links" in line:
                dirs += line.split("=", 1)[1].strip().strip("'\"").split()
    except OSError:
        pass
    dirs.append("/opt/wheels")
    for folder in dirs:
        hits = sorted(glob.glob(os.path.join(folder.removeprefix("file://"), f"torch-{PINS['torch']}-cp{sys.version_info.major}"
                                                f"{sys.version_info.minor}-*.whl")))
        if hits:
            return hits[-1]
    return None


def setup(force: bool = False) -> dict:
    """Create the nerfstudio venv and apply the workarounds; idempotent (stamp file ``nvsaug-setup.json``)."""
    if STAMP.is_file() and not force:
        st = json.loads(STAMP.read_text())
        if st.get("pins") == PINS and _vpy().is_file():
            print(f"setup: {VENV} is done ({STAMP}); --force-setup redoes it")
            return st
    t0 = time.perf_counter()
    # network check first: a clear message instead of a long pip retry loop
    p = subprocess.run([sys.executable, "-m", "pip", "index", "versions", "nerfstudio"], check=False, text=True,
                       capture_output=True, timeout=300)
    if p.returncode != 0 or "1.1.5" not in p.stdout:
        raise SystemExit(f"setup: cannot list nerfstudio on the package index (network?):\n{p.stdout}{p.stderr}")
    if force and VENV.exists():
        shutil.rmtree(VENV)
    if not _vpy().is_file():
        VENV.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
    wheel = _local_torch_wheel()
    torch_req = wheel or f"torch=={PINS['torch']}"
    extra = [] if wheel else ["--extra-index-url", TORCH_CPU_INDEX]
    print(f"setup: torch from {wheel or TORCH_CPU_INDEX}", flush=True)
    cmd = [str(_vpy()), "-m", "pip", "install", "--no-input", *extra, torch_req,
           f"torchvision=={PINS['torchvision']}", f"nerfstudio=={PINS['nerfstudio']}", f"tyro=={PINS['tyro']}"]
    print("setup: " + " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)
    t_pip = time.perf_counter() - t0
    patch = _worker(["patch-torchvision"])
    print(f"setup: torchvision guard: {patch}", flush=True)
    TORCH_HOME.mkdir(parents=True, exist_ok=True)
    alex = _worker(["dummy-alexnet"])
    print(f"setup: dummy AlexNet: {alex}", flush=True)
    chk = _worker(["check"])
    print(f"setup: check: {chk}", flush=True)
    du = subprocess.run(["du", "-sb", str(VENV)], check=False, text=True, capture_output=True).stdout.split()
    st = {"pins": PINS, "venv": str(VENV), "torch_from": wheel or TORCH_CPU_INDEX, "pip_s": t_pip,
          "setup_s": time.perf_counter() - t0, "venv_bytes": int(du[0]) if du else None, "patch": patch,
          "alexnet": alex, "check": chk, "date": time.strftime("%Y-%m-%d %H:%M:%S")}
    STAMP.write_text(json.dumps(st, indent=1))
    print(f"setup: done in {st['setup_s']:.0f} s (pip {t_pip:.0f} s), venv {st['venv_bytes'] / 1e9:.2f} GB")
    return st


# ----------------------------------------------------------------------------------------------------------
# cases: field.py's data, held-out views and truth
# ----------------------------------------------------------------------------------------------------------


def _pick(held: list[int], n: int) -> list[int]:
    """``n`` held-out frames spread evenly over field.py's held-out list (all for n <= 0)."""
    if n <= 0 or n >= len(held):
        return list(held)
    return [held[i] for i in np.unique(np.round(np.linspace(0, len(held) - 1, n)).astype(int))]


def basin_case(threads: int, n_views: int) -> dict:
    """field.py ``basin_case`` without the training: RECON, the world → RECON similarity, held-out frames."""
    from nvsaug.dataset import Camera
    from nvsaug.geometry import make_T
    from nvsaug.synth import render_true_views

    rec_dir, run_dir, _ = fb.basin_recon(threads, fresh=False)      # cached: synth / ingest / recon skipped
    rec, names, T_rec, T_gt, (s, R, t) = fb.basin_truth_frame(rec_dir, run_dir)
    field_dir = CACHE / "basin_field"
    cfg = json.loads((field_dir / "config.json").read_text())
    held = _pick([names.index(n) for n in cfg["eval"] if n in names], n_views)
    src = rec.meta.camera

    def views(W: int):
        H = round(W * src.height / src.width)
        truth = render_true_views("basin", T_gt[held], W, H, "clear").astype(np.float32) / 255.0
        return src.scaled(W, H), truth

    ri = rec.poses.index()
    return {"field_dir": field_dir, "cfg": cfg, "views": views, "field_py_width": 320,
            "eval_names": [names[i] for i in held],
            "eval_poses": np.stack([make_T(R @ T_gt[i, :3, :3], s * R @ T_gt[i, :3, 3] + t) for i in held]),
            "train_names": list(cfg["train"]), "train_T": rec.poses.matrices()[[ri[n] for n in cfg["train"]]],
            "load_image": rec.load_image, "train_camera": Camera.from_dict(cfg["train_camera"]),
            "data": str(rec_dir)}


def fox_case(threads: int, n_views: int) -> dict:
    """field.py ``fox_case`` without the training: fox_ds at fox_field's training size, held-out real views."""
    import cv2

    from nvsaug.dataset import Camera, read_dataset
    from nvsaug.exports import import_transforms

    ds_dir = CACHE / "fox_ds"
    if not (ds_dir / "dataset.json").is_file():
        if not fb.FOX.is_file():
            raise FileNotFoundError(f"{ds_dir} and {fb.FOX} not found")
        import_transforms(fb.FOX, ds_dir, overwrite=True)
    ds = read_dataset(ds_dir)
    src = ds.meta.camera
    field_dir = CACHE / "fox_field"
    cfg = json.loads((field_dir / "config.json").read_text())
    tc = Camera.from_dict(cfg["train_camera"])
    idx = ds.poses.index()
    held = _pick([idx[n] for n in cfg["eval"]], n_views)

    def views(W: int):
        H = round(W * tc.height / tc.width)
        cam = src.scaled(W, H)      # W = 270 → field.py's src.scaled(270, 480)
        truth = np.stack([cv2.resize(ds.load_image(ds.poses.images[i]), (cam.width, cam.height),
                                     interpolation=cv2.INTER_AREA) for i in held]).astype(np.float32) / 255.0
        return cam, truth

    return {"field_dir": field_dir, "cfg": cfg, "views": views, "field_py_width": tc.width,
            "eval_names": [ds.poses.images[i] for i in held], "eval_poses": ds.poses.matrices()[held],
            "train_names": list(cfg["train"]), "train_T": ds.poses.matrices()[[idx[n] for n in cfg["train"]]],
            "load_image": ds.load_image, "train_camera": tc, "data": str(ds_dir)}


# ----------------------------------------------------------------------------------------------------------
# our field
# ----------------------------------------------------------------------------------------------------------


def ours(case: dict, cam, truth: np.ndarray) -> list[dict]:
    """Our trained field (final + snapshots) on the case's held-out views at ``cam``'s size."""
    import torch

    from nvsaug.render.api import load_field

    field_dir, cfg = case["field_dir"], case["cfg"]
    stats = fb._train_stats(field_dir, int(cfg["config"]["rays_per_batch"]))
    # warm-up (loads the fused kernel) so that the first timed view does not carry it
    load_field(field_dir, device="cpu").render(case["eval_poses"][0], cam.scaled(max(8, cam.width // 8),
                                                                                 max(8, cam.height // 8)))
    rows = []
    cks = [(p, torch.load(p, map_location="cpu", weights_only=False)) for p in
           sorted((field_dir / "snapshots").glob("min_*.pt"), key=lambda p: float(p.stem[4:]))]
    for ck, st in [*cks, (None, None)]:
        r = fb._evaluate(field_dir, ck, case["eval_poses"], cam, truth)
        if st is None:
            mins, steps = stats["train_s"] / 60, stats["steps"]
        else:
            mins, steps = float(st["elapsed"]) / 60, int(st["step"])
        budget = float(cfg["config"]["minutes"]) if ck is None else float(ck.stem[4:])
        rows.append({"tool": "ours", "checkpoint": ck.name if ck else "field.pt", "minutes": mins,
                     "iterations": steps, "budget_minutes": budget, **r})
    return rows


# ----------------------------------------------------------------------------------------------------------
# nerfacto
# ----------------------------------------------------------------------------------------------------------


def _normalise(T: np.ndarray, box: dict) -> np.ndarray:
    """Camera-to-world (OpenCV) in our field's normalised frame → nerfstudio's (OpenGL axes)."""
    from nvsaug.geometry import opencv_to_opengl

    T = np.array(T, dtype=np.float64)
    T[..., :3, 3] = (T[..., :3, 3] - np.asarray(box["centre"])) / float(box["scale"])
    return opencv_to_opengl(T)


def _ns_camera(cam) -> dict:
    """nvsaug Camera (pixel centres at integers) → nerfstudio intrinsics (pixel centres at +0.5)."""
    k1, k2, p1, p2 = (list(cam.distortion) + [0.0] * 4)[:4]
    return {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx + 0.5, "cy": cam.cy + 0.5, "w": cam.width, "h": cam.height,
            "k1": k1, "k2": k2, "p1": p1, "p2": p2}


def write_ns_data(case: dict, dst: Path) -> Path:
    """nerfstudio ``transforms.json`` of the training frames only, images (PNG) at the train size."""
    import cv2

    from nvsaug.files import atomic_write_json

    if dst.exists():
        shutil.rmtree(dst)
    (dst / "images").mkdir(parents=True)
    cam, box = case["train_camera"], case["cfg"]["box"]
    frames = []
    for name, T in zip(case["train_names"], case["train_T"], strict=True):
        im = case["load_image"](name)
        if im.shape[:2] != (cam.height, cam.width):
            im = cv2.resize(im, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
        rel = f"images/{Path(name).stem}.png"
        cv2.imwrite(str(dst / rel), cv2.cvtColor(im, cv2.COLOR_RGB2BGR))
        frames.append({"file_path": rel, "transform_matrix": _normalise(T, box).tolist()})
    c = _ns_camera(cam)
    doc = {"camera_model": "OPENCV", "fl_x": c["fx"], "fl_y": c["fy"], "cx": c["cx"], "cy": c["cy"],
           "w": c["w"], "h": c["h"], "k1": c["k1"], "k2": c["k2"], "p1": c["p1"], "p2": c["p2"], "frames": frames}
    return atomic_write_json(dst / "transforms.json", doc)


def ns_train_args(name: str, data: Path, out: Path, ns_args: list[str]) -> list[str]:
    """``ns-train nerfacto`` arguments (option names checked against nerfstudio 1.1.5's ``--help``)."""
    never = "1000000000"
    return ["nerfacto", "--output-dir", str(out), "--experiment-name", name, "--timestamp", "run",
            "--machine.device-type", "cpu", "--machine.num-devices", "1",
            "--pipeline.model.implementation", "torch",
            "--pipeline.model.camera-optimizer.mode", "off",
            "--max-num-iterations", never, "--steps-per-save", "1", "--save-only-latest-checkpoint", "False",
            "--steps-per-eval-batch", never, "--steps-per-eval-image", never, "--steps-per-eval-all-images", never,
            "--vis", "tensorboard", "--viewer.quit-on-train-completion", "True", *ns_args,
            "nerfstudio-data", "--data", str(data), "--orientation-method", "none", "--center-method", "none",
            "--auto-scale-poses", "False", "--scale-factor", "1.0", "--eval-mode", "all"]


def _read_log(log: Path) -> list[dict]:
    if not log.is_file():
        return []
    out = []
    for line in log.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:   # a line cut by the kill
            pass
    return out


def _kill(proc: subprocess.Popen) -> None:
    for sig, wait in ((signal.SIGTERM, 10), (signal.SIGKILL, 10)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(wait)
            return
        except subprocess.TimeoutExpired:
            continue


def train_nerfacto(name: str, run: Path, minutes: float, threads: int, ns_args: list[str],
                   setup_timeout_s: float = 900) -> dict:
    """Train for ``minutes`` from the start of nerfstudio's training loop, then kill it (process group)."""
    out, log = run / "outputs", run / "steps.jsonl"
    for p in (out, log):
        shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
    args = ns_train_args(name, run / "data", out, ns_args)
    (run / "ns_train_args.json").write_text(json.dumps(args))
    t_launch = time.time()
    with (run / "train.log").open("w") as f:
        proc = subprocess.Popen([str(_vpy()), str(WORKER), "train", str(log), "--", *args], env=worker_env(threads),
                                stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
        deadline, last_print, killed = None, 0.0, False
        try:
            while proc.poll() is None:
                recs = _read_log(log)
                start = next((r for r in recs if r.get("event") == "start"), None)
                now = time.time()
                if deadline is None and start is not None:
                    deadline = start["t"] + minutes * 60
                    print(f"   nerfacto: training loop started after {start['t'] - t_launch:.0f} s of setup",
                          flush=True)
                if deadline is not None and now >= deadline:
                    _kill(proc)
                    killed = True
                    break
                if deadline is None and now - t_launch > setup_timeout_s:
                    _kill(proc)
                    raise RuntimeError(f"nerfacto did not start training in {setup_timeout_s:.0f} s; "
                                       f"see {run / 'train.log'}")
                cks = [r for r in recs if r.get("event") == "ckpt"]
                if cks and now - last_print > 60:
                    last_print = now
                    print(f"   nerfacto: step {cks[-1]['step']} at {(cks[-1]['t'] - start['t']) / 60:.1f} min",
                          flush=True)
                time.sleep(1.0)
        except BaseException:
            _kill(proc)
            raise
    rc = proc.returncode
    recs = _read_log(log)
    start = next((r for r in recs if r.get("event") == "start"), None)
    cks = [r for r in recs if r.get("event") == "ckpt"]
    if start is None or not cks:
        tail = (run / "train.log").read_text()[-3000:]
        raise RuntimeError(f"nerfacto: no complete checkpoint (rc {rc}, killed {killed}); train.log tail:\n{tail}")
    last = cks[-1]
    ck_dir = Path(last["ckpt"]).parent
    for p in ck_dir.glob("step-*.ckpt"):          # a checkpoint being written at the kill is not in the log
        if p != Path(last["ckpt"]) and int(p.stem.split("-")[1]) > last["step"]:
            p.unlink()
    ts = [start["t"]] + [r["t"] for r in cks]
    its = np.diff(ts)
    return {"setup_s": start["t"] - t_launch, "budget_minutes": minutes, "killed_at_deadline": killed, "rc": rc,
            "iterations": int(last["step"]) + 1, "minutes": (last["t"] - start["t"]) / 60, "step": int(last["step"]),
            "s_per_iteration_median": float(np.median(its)) if len(its) else None,
            "s_per_iteration": [float(x) for x in its], "config": str(ck_dir.parent / "config.yml"),
            "threads_in_worker": start.get("threads"), "run_dir": str(run)}


def render_nerfacto(tr: dict, case: dict, cam, truth: np.ndarray, run: Path, threads: int) -> dict:
    poses = _normalise(case["eval_poses"], case["cfg"]["box"])
    rdir = run / f"render_{cam.width}x{cam.height}"
    shutil.rmtree(rdir, ignore_errors=True)
    rdir.mkdir(parents=True)
    (rdir / "cams.json").write_text(json.dumps({"c2w": poses.tolist(), "camera": _ns_camera(cam),
                                                "names": case["eval_names"]}))
    t0 = time.perf_counter()
    p = subprocess.run([str(_vpy()), str(WORKER), "render", tr["config"], str(tr["step"]), str(rdir / "cams.json"),
                        str(rdir)], check=False, env=worker_env(threads), text=True, stdout=subprocess.PIPE,
                       stderr=subprocess.STDOUT)
    (rdir / "render.log").write_text(p.stdout)
    for line in p.stdout.splitlines():
        if line.startswith("   nerfacto view"):
            print(line, flush=True)
    if p.returncode != 0:
        raise RuntimeError(f"nerfacto render failed (rc {p.returncode}):\n{p.stdout[-4000:]}")
    rec = json.loads((rdir / "render.json").read_text())
    ps, ss = [], []
    for i, gt in enumerate(truth):
        img = np.load(rdir / f"view_{i:02d}.npy")
        if img.shape != gt.shape:
            raise RuntimeError(f"nerfacto render {img.shape} != truth {gt.shape}")
        ps.append(fb._psnr(img, gt))
        ss.append(fb._ssim(img, gt))
    return {"psnr": float(np.mean(ps)), "ssim": float(np.mean(ss)), "psnr_min": float(np.min(ps)), "views": len(ps),
            "render_rays_per_s": rec["rays"] / max(sum(rec["view_s"]), 1e-9), "render_load_s": rec["load_s"],
            "render_wall_s": time.perf_counter() - t0, "render_dir": str(rdir)}


# ----------------------------------------------------------------------------------------------------------
# driver
# ----------------------------------------------------------------------------------------------------------


def run_case(name: str, a) -> dict:
    import torch

    torch.set_num_threads(a.threads)
    case = basin_case(a.threads, a.eval_views) if name == "basin" else fox_case(a.threads, a.eval_views)
    cam, truth = case["views"](a.eval_width)
    res = {"case": name, "status": "ok", "eval_size": f"{cam.width}x{cam.height}", "eval_views": case["eval_names"],
           "train_images": len(case["train_names"]), "train_size": f"{case['train_camera'].width}x"
           f"{case['train_camera'].height}", "data": case["data"], "field_dir": str(case["field_dir"]), "rows": []}
    mean = truth.reshape(-1, 3).mean(0)
    res["rows"].append({"tool": "mean colour", "psnr": float(np.mean([fb._psnr(np.broadcast_to(mean, t.shape), t)
                                                                      for t in truth])),
                        "ssim": float(np.mean([fb._ssim(np.ascontiguousarray(np.broadcast_to(mean, t.shape)), t)
                                               for t in truth])), "eval_size": res["eval_size"]})
    print(f"   {name}: {len(case['train_names'])} training frames at {res['train_size']}, held-out "
          f"{', '.join(case['eval_names'])} at {res['eval_size']}", flush=True)
    for r in ours(case, cam, truth):
        res["rows"].append({**r, "eval_size": res["eval_size"]})
    W0 = case["field_py_width"]
    if W0 != a.eval_width:   # our field at field.py's own eval size too (cheap), for comparison with field.json
        cam0, truth0 = case["views"](W0)
        for r in ours(case, cam0, truth0):
            res["rows"].append({**r, "eval_size": f"{cam0.width}x{cam0.height}"})
    for r in res["rows"]:
        if r["tool"] == "ours":
            print(f"   ours {r['checkpoint']:10s} {r['eval_size']:8s} PSNR {r['psnr']:.2f} SSIM {r['ssim']:.3f}",
                  flush=True)
    run = a.work / name
    run.mkdir(parents=True, exist_ok=True)
    if a.render_only:
        tr = json.loads((run / "train.json").read_text())
    else:
        write_ns_data(case, run / "data")
        print(f"   nerfacto: training {a.minutes:g} min (threads {a.threads}) in {run}", flush=True)
        tr = train_nerfacto(name, run, a.minutes, a.threads, a.ns_arg)
        (run / "train.json").write_text(json.dumps(tr, indent=1))
    print(f"   nerfacto: {tr['iterations']} iterations in {tr['minutes']:.1f} min "
          f"(median {tr['s_per_iteration_median'] or float('nan'):.1f} s/it, setup {tr['setup_s']:.0f} s); rendering "
          f"{len(truth)} view(s) at {res['eval_size']}", flush=True)
    ev = render_nerfacto(tr, case, cam, truth, run, a.threads)
    res["rows"].append({"tool": "nerfacto", "checkpoint": f"step-{tr['step']:09d}.ckpt", "minutes": tr["minutes"],
                        "iterations": tr["iterations"], "budget_minutes": tr["budget_minutes"],
                        "eval_size": res["eval_size"], **ev, "train": tr})
    return res


def table(res: dict) -> str:
    lines = ["| tool | case | minutes (budget) | iterations | eval size | views | PSNR | SSIM | render rays/s |",
             "|---|---|---|---|---|---|---|---|---|"]
    for c in res["cases"]:
        if c["status"] != "ok":
            lines.append(f"| - | {c['case']} | {c['status']}: {c.get('error', '')[:200]} |")
            continue
        for r in c["rows"]:
            mins = f"{r['minutes']:.1f} ({r['budget_minutes']:g})" if "minutes" in r else "-"
            tool = r["tool"] + (f" {r['checkpoint']}" if r["tool"] == "ours" else "")
            rays = f"{r['render_rays_per_s']:,.0f}" if "render_rays_per_s" in r else "-"
            lines.append(f"| {tool} | {c['case']} | {mins} | {r.get('iterations', '-')} | {r['eval_size']} | "
                         f"{r.get('views', len(c['eval_views']))} | {r['psnr']:.2f} | {r['ssim']:.3f} | {rays} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--setup", action="store_true", help="create the nerfstudio venv (network; once) and exit")
    ap.add_argument("--force-setup", action="store_true", help="redo --setup from scratch")
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--minutes", type=float, default=10.0, help="nerfacto training wall time per case")
    ap.add_argument("--eval-views", type=int, default=3, help="held-out views (spread over field.py's; 0 = all)")
    ap.add_argument("--eval-width", type=int, default=160,
                    help="eval width of both tools (nerfacto renders ~1 k rays/s here; field.py: basin 320, fox 270)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--work", type=Path, default=WORK, help="nerfacto data / runs / renders (outside the repo)")
    ap.add_argument("--render-only", action="store_true", help="re-render the last nerfacto run of each case")
    ap.add_argument("--out", type=Path, default=OUT / "nerfacto_compare.json", help="results JSON")
    ap.add_argument("--ns-arg", action="append", default=[],
                    help="extra ns-train option before the dataparser, e.g. --ns-arg=--pipeline.datamanager."
                         "train-num-rays-per-batch --ns-arg=1024 (default: nerfacto's own settings)")
    a = ap.parse_args()
    if a.setup or a.force_setup:
        setup(force=a.force_setup)
        return
    if not (STAMP.is_file() and _vpy().is_file()):
        raise SystemExit(f"no nerfstudio venv at {VENV}: run `{sys.argv[0]} --setup` first")
    cases = a.cases.split(",")
    for c in cases:
        if c not in CASES:
            raise SystemExit(f"unknown case {c!r}; cases: {', '.join(CASES)}")
    res: dict = {"minutes": a.minutes, "eval_width": a.eval_width, "eval_views": a.eval_views, "threads": a.threads,
                 "nerfstudio": json.loads(STAMP.read_text()).get("check"), "loadavg_start": os.getloadavg(),
                 "cpu_count": os.cpu_count(), "cases": []}
    for c in cases:
        print(f"== {c}", flush=True)
        t0 = time.perf_counter()
        try:
            row = run_case(c, a)
        except Exception as e:  # noqa: BLE001 - a failed case is reported, the others still run
            row = {"case": c, "status": "failed", "error": f"{type(e).__name__}: {e}"}
            print(f"   {row['error'][:3000]}", flush=True)
        row["case_wall_s"] = time.perf_counter() - t0
        res["cases"].append(row)
    res["loadavg_end"] = os.getloadavg()
    from nvsaug.files import atomic_write_json

    a.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(a.out, res)
    print()
    print(table(res))
    print(f"\nours: field.py's trained fields (field.pt / snapshots), minutes = their training time; nerfacto: "
          f"nerfstudio {PINS['nerfstudio']} on the CPU (torch implementation), minutes = training loop wall time "
          f"to its last checkpoint (budget in brackets).")
    print(f"load average (1/5/15 min) at start {res['loadavg_start']}, at end {res['loadavg_end']} on "
          f"{res['cpu_count']} CPUs")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
