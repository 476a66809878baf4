"""Worker of ``benchmarks/nerfacto_compare.py``: runs INSIDE the separate nerfstudio venv, never in ours.

Subcommands (the driver calls them; each prints one JSON line prefixed ``RESULT `` where it has a result)::

    check                                    versions + builds nerfacto's LPIPS (checks the dummy AlexNet)
    patch-torchvision                        guard torchvision's fake-kernel registrations (see below)
    dummy-alexnet                            write random AlexNet weights where torchvision looks for them
    train LOG -- NS_TRAIN_ARGS...            ``ns-train`` with two hooks: a start marker and a per-step
                                             checkpoint log (LOG, jsonl)
    render CONFIG_YML CKPT_STEP CAMS_JSON OUT_DIR
                                             renders the poses of CAMS_JSON with the trained nerfacto; writes
                                             ``view_XX.npy`` (H, W, 3 float32 in [0, 1]) and ``render.json``

Why the torchvision guard: the torch 2.13.0 CPU wheel pairs with no PyPI torchvision (they are CUDA builds);
torchvision 0.28.0's C++ ops then fail to load and ``torchvision/_meta_registrations.py`` dies at import on
``torch.library.register_fake("torchvision::nms")`` ("operator torchvision::nms does not exist"). The guard
registers those fakes only where the ops exist. nerfacto needs none of torchvision's C++ ops.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

GUARD_MARK = "# nvsaug-guard"
GUARD_DEF = f'''
def _nvsaug_register_fake(name):  {GUARD_MARK}: only where the C++ extension registered the op
    def wrap(fn):
        if torchvision.extension._has_ops():
            return torch.library.register_fake(name)(fn)
        return fn

    return wrap

'''


def _result(obj: dict) -> None:
    print("RESULT " + json.dumps(obj), flush=True)


def patch_torchvision() -> None:
    import importlib.util

    spec = importlib.util.find_spec("torchvision")  # finds the package without importing it (import fails)
    path = Path(spec.origin).parent / "_meta_registrations.py"
    src = path.read_text()
    if GUARD_MARK in src:
        _result({"patched": str(path), "already": True})
        return
    n = src.count("@torch.library.register_fake(")
    if n == 0:
        _result({"patched": str(path), "already": False, "note": "no register_fake decorators; left alone"})
        return
    anchor = "@functools.lru_cache(None)\ndef get_meta_lib():"
    if anchor not in src:
        raise SystemExit(f"{path}: layout changed (no get_meta_lib); patch by hand")
    src = src.replace("@torch.library.register_fake(", "@_nvsaug_register_fake(")
    src = src.replace(anchor, GUARD_DEF.lstrip("\n") + "\n" + anchor, 1)
    path.write_text(src)
    _result({"patched": str(path), "already": False, "decorators_guarded": n})


def dummy_alexnet() -> None:
    """Random AlexNet weights at the path torchvision downloads to (``$TORCH_HOME/hub/checkpoints``).

    nerfacto builds torchmetrics' LPIPS (AlexNet backbone, pretrained) in ``populate_modules`` even though this
    benchmark never uses LPIPS; with no way to download the real weights, a random file lets it build."""
    import torch
    from torch.hub import get_dir
    from torchvision.models import AlexNet_Weights, alexnet

    url = AlexNet_Weights.IMAGENET1K_V1.url
    dst = Path(get_dir()) / "checkpoints" / os.path.basename(url)
    if not dst.is_file():
        dst.parent.mkdir(parents=True, exist_ok=True)
        torch.manual_seed(0)
        torch.save(alexnet(weights=None).state_dict(), dst)
    _result({"alexnet": str(dst), "bytes": dst.stat().st_size})


def check() -> None:
    import nerfstudio  # noqa: F401
    import torch
    import torchvision
    from nerfstudio.configs.method_configs import all_methods
    from torchmetrics.image.lpip import LearnedPerceptualImagePatchSimilarity

    LearnedPerceptualImagePatchSimilarity(normalize=True)  # loads the (dummy) AlexNet; fails without it
    from importlib.metadata import version

    _result({"python": sys.version.split()[0], "torch": torch.__version__, "torchvision": torchvision.__version__,
             "torchvision_ops": bool(torchvision.extension._has_ops()), "nerfstudio": version("nerfstudio"),
             "tyro": version("tyro"), "nerfacc": version("nerfacc"), "numpy": version("numpy"),
             "nerfacto": "nerfacto" in all_methods})


def train(log: Path, ns_args: list[str]) -> None:
    """``ns-train`` itself (nerfstudio.scripts.train.entrypoint) with two hooks on its Trainer:

    * ``Trainer.train`` writes ``{"event": "start", "t": ...}`` to LOG when the training loop starts (after
      data loading and model setup): the driver's wall-time budget runs from there;
    * ``Trainer.save_checkpoint`` (``--steps-per-save 1``) appends ``{"step", "t", "ckpt"}`` once the file is
      complete and deletes all but the last two checkpoints; step 0 is saved too.
    A checkpoint not in LOG may be partial (the driver kills the process at the deadline)."""
    from nerfstudio.engine import trainer as tr

    log = Path(log)

    def write(rec: dict) -> None:
        with log.open("a") as f:
            f.write(json.dumps(rec) + "\n")
            f.flush()
            os.fsync(f.fileno())

    orig_train, orig_iter, orig_save = tr.Trainer.train, tr.Trainer.train_iteration, tr.Trainer.save_checkpoint

    def train_hook(self):
        write({"event": "start", "t": time.time(), "threads": __import__("torch").get_num_threads()})
        return orig_train(self)

    def iter_hook(self, step):
        out = orig_iter(self, step)
        if step == 0:   # ns-train's loop saves from step 1 on (step_check skips 0)
            self.save_checkpoint(0)
        return out

    def save_hook(self, step):
        orig_save(self, step)
        ck = Path(self.checkpoint_dir) / f"step-{step:09d}.ckpt"
        write({"event": "ckpt", "step": int(step), "t": time.time(), "ckpt": str(ck)})
        for old in sorted(Path(self.checkpoint_dir).glob("step-*.ckpt"))[:-2]:
            old.unlink(missing_ok=True)

    tr.Trainer.train, tr.Trainer.train_iteration, tr.Trainer.save_checkpoint = train_hook, iter_hook, save_hook
    from nerfstudio.scripts.train import entrypoint

    sys.argv = ["ns-train", *ns_args]
    entrypoint()


def render(config_yml: Path, step: int, cams_json: Path, out_dir: Path) -> None:
    """Poses in CAMS_JSON are nerfstudio camera-to-world (OpenGL axes) in the frame of the transforms.json;
    the dataparser transform saved beside the config (identity/1 when orientation, centring and scaling are
    off) is applied here. Intrinsics: nerfstudio convention (pixel centres at +0.5)."""
    import numpy as np
    import torch
    from nerfstudio.cameras.cameras import Cameras, CameraType
    from nerfstudio.utils.eval_utils import eval_setup

    config_yml, out_dir = Path(config_yml), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    spec = json.loads(Path(cams_json).read_text())
    t0 = time.perf_counter()

    def at_step(config):
        config.load_step = int(step)      # the last complete checkpoint (eval_setup would take the newest file)
        return config

    _, pipeline, ckpt, loaded_step = eval_setup(config_yml, test_mode="inference", update_config_callback=at_step)
    load_s = time.perf_counter() - t0

    dp = json.loads((config_yml.parent / "dataparser_transforms.json").read_text())
    T_dp = np.eye(4)
    T_dp[:3, :] = np.asarray(dp["transform"], dtype=np.float64)
    scale = float(dp["scale"])
    c2w = np.asarray(spec["c2w"], dtype=np.float64)                      # (N, 4, 4) OpenGL axes
    c2w = T_dp[None] @ c2w
    c2w[:, :3, 3] *= scale
    c = spec["camera"]
    n = len(c2w)
    dist = torch.tensor([c["k1"], c["k2"], 0.0, 0.0, c["p1"], c["p2"]], dtype=torch.float32)
    cams = Cameras(camera_to_worlds=torch.from_numpy(c2w[:, :3, :4]).float(),
                   fx=torch.full((n, 1), c["fx"]), fy=torch.full((n, 1), c["fy"]),
                   cx=torch.full((n, 1), c["cx"]), cy=torch.full((n, 1), c["cy"]),
                   width=torch.full((n, 1), c["w"], dtype=torch.int64),
                   height=torch.full((n, 1), c["h"], dtype=torch.int64),
                   distortion_params=dist.expand(n, 6).clone() if any(dist.tolist()) else None,
                   camera_type=CameraType.PERSPECTIVE)
    times = []
    for i in range(n):
        t1 = time.perf_counter()
        with torch.no_grad():
            out = pipeline.model.get_outputs_for_camera(cams[i:i + 1])
        times.append(time.perf_counter() - t1)
        rgb = out["rgb"].clamp(0, 1).float().cpu().numpy().astype(np.float32)
        np.save(out_dir / f"view_{i:02d}.npy", rgb)
        print(f"   nerfacto view {i + 1}/{n}: {c['w']}x{c['h']} in {times[-1]:.1f} s "
              f"({c['w'] * c['h'] / times[-1]:.0f} rays/s)", flush=True)
    rec = {"ckpt": str(ckpt), "step": int(loaded_step), "load_s": load_s, "view_s": times,
           "threads": torch.get_num_threads(), "rays": int(c["w"] * c["h"] * n)}
    (out_dir / "render.json").write_text(json.dumps(rec))
    _result(rec)


def main() -> None:
    threads = int(os.environ.get("NVSAUG_THREADS", "0") or 0)
    if threads > 0:
        import torch

        torch.set_num_threads(threads)
    cmd, args = sys.argv[1], sys.argv[2:]
    if cmd == "check":
        check()
    elif cmd == "patch-torchvision":
        patch_torchvision()
    elif cmd == "dummy-alexnet":
        dummy_alexnet()
    elif cmd == "train":
        if len(args) < 2 or args[1] != "--":
            raise SystemExit("usage: nerfacto_worker.py train LOG -- NS_TRAIN_ARGS...")
        train(Path(args[0]), args[2:])
    elif cmd == "render":
        render(Path(args[0]), int(args[1]), Path(args[2]), Path(args[3]))
    else:
        raise SystemExit(f"unknown subcommand {cmd!r}")


if __name__ == "__main__":
    main()
