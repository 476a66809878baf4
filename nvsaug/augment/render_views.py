"""`render-views`: render a set of world poses through a field (or a mesh) into a dataset of kind ``nvs``.

Output layout (the shared dataset format plus per-image render products)::

    OUT/
      dataset.json        kind "nvs", camera = source camera scaled to W×H, provenance (renderer digest,
                          source dataset, posegen parameters and counts, render settings, counts)
      poses.csv           image,t_ns,x,y,z,qw,qx,qy,qz + the input's extra columns (e.g. source_image)
                          + confidence, accumulation, depth_spread, trust, support, unsupported, observed, floater
                            [, low_confidence]
      images/<name>       RGB render (PNG unless the input name says otherwise)
      depth/<stem>.png    uint16 depth along camera z in millimetres, 0 = no depth (accumulation below
                          ``depth_min_accumulation``); values clipped to 65 535 mm
      accumulation/<stem>.png  uint8, accumulated opacity × 255
      .render_views/      plan.json + plan.csv (what is being rendered), done/<name>.json (one record per
                          finished image: the commit marker), report.json (timings; not part of the result)

Per-image confidence (accumulated opacity and depth spread):
``confidence = mean_p[ a(p) · 1(a(p) ≥ a_min ∧ σ_d(p) ≤ ρ·d(p)) ]`` with accumulation ``a``, depth ``d``,
depth spread ``σ_d`` (the field's depth_std), ``ρ = spread_rel``: the opaque, sharply localised fraction of
the image. ``depth_spread`` = median relative spread ``σ_d/d`` over opaque pixels. Renders with
``confidence < min_confidence`` or ``trust < min_trust`` (``trust``: 0.5 where a fifth of the image is surface
that the training views do not confirm, :mod:`nvsaug.render.trust`; NaN for renderers without training views) are dropped (``low_confidence="drop"``) or kept with ``low_confidence=1``
(``"flag"``); both are counted.

Anti-aliasing (``supersample`` s > 1): each view is rendered at ``s·W × s·H`` (the camera scaled) and each s×s block
of pixels is averaged, as a camera pixel integrates its footprint; confidence and trust are scored on the averaged
image at W×H.

Resume: each image's files are written atomically (temp + rename), then its record; an image counts as
done only when its record exists, so a run killed at any moment and rerun with the same arguments
renders the rest and ends with the same files as an uninterrupted run. ``poses.csv`` and
``dataset.json`` are written last.

Parallelism: ``workers > 1`` runs local spawn processes; ``workers = 0`` (the default) chooses
(:func:`auto_workers`): one single-threaded process per core for field renders on the CPU once each has
``AUTO_VIEWS_PER_WORKER`` views to render, else one process on all cores; ``ray`` (``"local"``, ``"auto"`` or an
address) shards the poses over Ray actors. Each worker loads the renderer once and returns encoded PNG bytes;
only the driver writes, so a cluster needs no shared output folder (the field folder must be readable
on every node).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Iterator, Protocol

import numpy as np

from nvsaug.errors import ConfigError, NvsaugError
from nvsaug.dataset import Camera, DatasetError, DatasetMeta, encode_image, poses_to_csv, read_dataset, read_poses_csv, write_dataset_files
from nvsaug.files import atomic_write_bytes, confined_path, file_digest, atomic_write_json, atomic_write_text
from nvsaug.geometry import DEFAULT_T_BODY_CAMERA
from nvsaug.render.trust import TRUST_COLUMNS, image_confidence
from nvsaug.stage import digest as stage_digest

STATE_DIR = ".render_views"
STAT_COLUMNS = ("confidence", "accumulation", "depth_spread") + TRUST_COLUMNS


class Renderer(Protocol):
    camera: Camera
    digest: str

    def render(self, T_wc: np.ndarray, camera: Camera, appearance: int | None = None) -> Any: ...


@dataclass
class RenderViewsConfig:
    width: int = 224
    height: int = 224
    min_confidence: float = 0.0
    #: renders with trust below this (nvsaug.render.trust: how much of the view the training views confirm) are dropped /
    #: flagged like low confidence ones
    min_trust: float = 0.0
    low_confidence: str = "drop"          #: "drop" | "flag"
    spread_rel: float = 0.1               #: ρ: a pixel is sharp when depth_std ≤ ρ · depth
    depth_min_accumulation: float = 0.5   #: a_min: opaque enough to carry a depth
    appearance: int | None = None         #: appearance embedding index (None: the field's default)
    #: field renders: samples per ray (None: the field's training value). 16 renders the paper benchmark's D4 (both
    #: kinds of run, 48 views against the true views) within 0.03 dB mean and 0.08 dB worst of 24, and 0.05 / 0.16 dB
    #: of 32, at 1.3× the speed of 24 (the D4 render budget); 12 loses 0.09 / 0.24 dB against 32
    fine_samples: int | None = 16
    coarse_stride: int | None = None      #: field renders: shared coarse pass s×s (None: the field's auto rule)
    workers: int = 0                      #: worker processes; 0 = auto_workers (one per core for long CPU field runs)
    ray: str | None = None                #: None | "local" | "auto" | "ray://host:port" / "host:port"
    batch: int = 4                        #: poses per task
    device: str = "auto"
    overwrite: bool = False
    #: render the plan in a seeded random order until this many views pass (min_trust, min_confidence), then stop;
    #: None renders the whole plan. The plan (posegen's --count, render-views' --max-planned) is the budget
    keep: int | None = None
    order_seed: int = 0
    #: render at s× the width and height and average each s×s block (an area prefilter, as a camera's pixel
    #: integrates its footprint): anti-aliased views at s² the render time; 1 renders one ray per pixel
    supersample: int = 1

    def __post_init__(self):
        if self.width < 8 or self.height < 8:
            raise ConfigError(f"output size must be at least 8×8, got {self.width}×{self.height}")
        if self.low_confidence not in ("drop", "flag"):
            raise ConfigError(f"low_confidence must be 'drop' or 'flag', got {self.low_confidence!r}")
        if self.workers < 0 or self.batch < 1:
            raise ConfigError("workers must be ≥ 0 (0: auto) and batch ≥ 1")
        if self.fine_samples is not None and self.fine_samples < 2:
            raise ConfigError(f"fine_samples must be ≥ 2 (or None: the field's value), got {self.fine_samples}")
        if self.coarse_stride is not None and self.coarse_stride < 1:
            raise ConfigError(f"coarse_stride must be ≥ 1 (or None: auto), got {self.coarse_stride}")
        if self.keep is not None and self.keep < 1:
            raise ConfigError(f"keep (views wanted) must be ≥ 1, got {self.keep}")
        if not 1 <= self.supersample <= 8:
            raise ConfigError(f"supersample must be 1–8 (rays per pixel side), got {self.supersample}")

    def result_params(self) -> dict:
        """The settings that change the output (not how it is computed)."""
        params = {k: getattr(self, k) for k in ("width", "height", "min_confidence", "min_trust", "low_confidence",
                                                "spread_rel", "depth_min_accumulation", "appearance",
                                                "fine_samples", "coarse_stride", "keep", "order_seed")}
        if self.supersample != 1:  # absent at 1, so that the outputs made before the option keep their hash
            params["supersample"] = self.supersample
        return params


@dataclass(frozen=True)
class RendererSpec:
    """A picklable recipe that workers use to load the renderer once: ``kind`` "field" or "mesh"."""

    kind: str
    path: str
    device: str = "auto"
    camera: dict | None = None  # the source camera (mesh only; a field knows its own)

    def load(self) -> Renderer:
        if self.kind == "field":
            from nvsaug.render.api import load_field

            return load_field(Path(self.path), device=self.device)
        if self.kind == "mesh":
            from nvsaug.augment.mesh_renderer import MeshRenderer

            if self.camera is None:
                raise ConfigError("a mesh renderer needs the source camera (give --from or --source DATASET)")
            return MeshRenderer(self.path, Camera(**self.camera))
        raise ConfigError(f"unknown renderer kind {self.kind!r} (field | mesh)")


# --------------------------------------------------------------------------------------------
# One image: render, score, encode (runs in workers)
# --------------------------------------------------------------------------------------------


def _png(img: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


def block_average(out, s: int, height: int, width: int) -> SimpleNamespace:
    """A render of ``s·width × s·height`` pixels as ``width × height``: rgb, accumulation and depth_std are the
    means of each s×s block; depth is the accumulation-weighted mean over the block's pixels with a depth (0
    where none has one)."""
    def blocks(a: np.ndarray) -> np.ndarray:
        a = np.asarray(a, np.float32)
        return a.reshape(height, s, width, s, *a.shape[2:])

    acc = np.clip(np.asarray(out.accumulation, np.float32), 0.0, 1.0).reshape(height * s, width * s)
    depth = np.asarray(out.depth, np.float32).reshape(height * s, width * s)
    has = np.isfinite(depth) & (depth > 0)
    w = np.where(has, acc, 0.0)
    wsum = blocks(w).sum((1, 3))
    dsum = blocks(np.where(has, depth, 0.0) * w).sum((1, 3))
    std = getattr(out, "depth_std", None)
    std = np.zeros_like(depth) if std is None else np.nan_to_num(np.asarray(std, np.float32).reshape(depth.shape))
    return SimpleNamespace(rgb=blocks(out.rgb).mean((1, 3)), accumulation=blocks(acc).mean((1, 3)),
                           depth=np.where(wsum > 0, dsum / np.maximum(wsum, 1e-12), 0.0).astype(np.float32),
                           depth_std=blocks(std).mean((1, 3)))


def render_one(renderer: Renderer, job: tuple[int, str, list], camera: Camera, params: dict) -> dict:
    """Render job ``(index, name, T_wc)``; return encoded files and the confidence statistics (of the
    block-averaged image when ``params["supersample"]`` > 1)."""
    idx, name, T = job
    opts = ({"fine_samples": params.get("fine_samples"), "coarse_stride": params.get("coarse_stride")}
            if getattr(renderer, "accepts_render_options", False) else {})
    H, W = camera.height, camera.width
    s = int(params.get("supersample", 1))
    cam_r = camera.scaled(W * s, H * s) if s > 1 else camera
    out = renderer.render(np.asarray(T, dtype=np.float64), cam_r, params["appearance"], **opts)
    if s > 1:
        out = block_average(out, s, H, W)
    rgb = np.asarray(out.rgb, dtype=np.float32)
    depth = np.asarray(out.depth, dtype=np.float32).reshape(H, W)
    acc = np.clip(np.asarray(out.accumulation, dtype=np.float32).reshape(H, W), 0.0, 1.0)
    if rgb.shape != (H, W, 3):
        raise ValueError(f"renderer returned rgb of shape {rgb.shape}, expected {(H, W, 3)}")
    valid = (acc >= params["depth_min_accumulation"]) & np.isfinite(depth) & (depth > 0)
    cues = image_confidence(out, params["depth_min_accumulation"], params["spread_rel"])
    trust = renderer.trust(np.asarray(T, dtype=np.float64), camera, out) if hasattr(renderer, "trust") else {}
    rgb8 = (np.clip(np.nan_to_num(rgb), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    depth_mm = np.where(valid, np.clip(np.round(depth * 1000.0), 1, 65535), 0).astype(np.uint16)
    acc8 = (acc * 255.0 + 0.5).astype(np.uint8)
    return {
        "index": idx, "name": name, "confidence": cues["confidence"], "accumulation": cues["accumulation"],
        "depth_spread": cues["depth_spread"], **{k: float(trust.get(k, float("nan"))) for k in TRUST_COLUMNS},
        "rgb": encode_image(name, rgb8), "depth": _png(depth_mm), "acc": _png(acc8),
        "worker": f"{os.uname().nodename}:{os.getpid()}",
    }


# --------------------------------------------------------------------------------------------
# Executors: serial, local processes, Ray actors. Each yields results as they complete.
# --------------------------------------------------------------------------------------------

_WORKER: dict = {}


def _load(spec_or_renderer):
    return spec_or_renderer.load() if isinstance(spec_or_renderer, RendererSpec) else spec_or_renderer


def _proc_init(spec_or_renderer, threads: int) -> None:
    import sys

    _WORKER["renderer"] = _load(spec_or_renderer)
    if "torch" in sys.modules:  # a field renderer: share the cores between the workers
        sys.modules["torch"].set_num_threads(threads)
    _WORKER["loads"] = _WORKER.get("loads", 0) + 1


def _proc_batch(jobs: list, camera: Camera, params: dict) -> list[dict]:
    res = [render_one(_WORKER["renderer"], j, camera, params) for j in jobs]
    for r in res:
        r["loads"] = _WORKER["loads"]
    return res


class _RenderActor:
    """Ray actor: loads the renderer once in ``__init__``, then renders batches."""

    def __init__(self, spec_or_renderer, threads: int = 1):
        _proc_init(spec_or_renderer, threads)

    def render_batch(self, jobs: list, camera: Camera, params: dict) -> list[dict]:
        return _proc_batch(jobs, camera, params)


def _batches(jobs: list, n: int) -> list[list]:
    return [jobs[i:i + n] for i in range(0, len(jobs), n)]


#: auto workers: a field on the CPU renders in one single-threaded process per core (at most AUTO_MAX_WORKERS) when
#: each has at least this many views to render, since a worker's start (field, trust's training-view depth maps)
#: costs ≈ 10 s. Measured on 2 cores (paper benchmark's aimed field, 224², docs/results.md): 2 processes render
#: 1.5–1.7× the views per second of one process on both cores, which leaves cores idle in its serial steps
AUTO_VIEWS_PER_WORKER = 64
AUTO_MAX_WORKERS = 8


def _workers(conf: RenderViewsConfig, spec, local, n_views: int) -> int:
    """The local worker processes for ``n_views`` renders: ``conf.workers``, or :func:`auto_workers` when it is 0."""
    return conf.workers or auto_workers(spec, local, n_views)


def auto_workers(spec, local, n_views: int, cpus: int | None = None) -> int:
    """Processes for ``workers = 0``: ``min(cpus, AUTO_MAX_WORKERS, n_views // AUTO_VIEWS_PER_WORKER)`` for a
    field (a :class:`RendererSpec` the workers can load) on the CPU, else 1 (a GPU, a mesh, a renderer object)."""
    if not isinstance(spec, RendererSpec) or spec.kind != "field":
        return 1
    device = getattr(local, "device", None)
    if getattr(device, "type", str(device)) != "cpu":
        return 1
    cpus = cpus or os.cpu_count() or 1
    return max(1, min(cpus, AUTO_MAX_WORKERS, n_views // AUTO_VIEWS_PER_WORKER))


def _run_serial(jobs, renderer, camera, params) -> Iterator[dict]:
    for j in jobs:
        r = render_one(renderer, j, camera, params)
        r["loads"] = 1
        yield r


def _run_processes(jobs, spec_or_renderer, camera, params, workers: int, batch: int) -> Iterator[dict]:
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    threads = max(1, (os.cpu_count() or 1) // workers)
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_proc_init,
                             initargs=(spec_or_renderer, threads)) as ex:
        todo = _batches(jobs, batch)[::-1]
        running = set()
        while todo or running:
            while todo and len(running) < 2 * workers:
                running.add(ex.submit(_proc_batch, todo.pop(), camera, params))
            done, running = wait(running, return_when=FIRST_COMPLETED)
            for f in done:
                yield from f.result()


def ray_init(address: str, num_cpus: int | None = None) -> bool:
    """Connect to (``auto`` / address) or start (``local``) Ray; True when this call started it.

    A local instance uses ``num_cpus`` (default 2), no dashboard, and ``$NVSAUG_RAY_TMPDIR`` as its
    temporary folder when set.
    """
    import ray

    if ray.is_initialized():
        return False
    if address == "local":
        kw = {"num_cpus": num_cpus or 2, "include_dashboard": False, "log_to_driver": False}
        if os.environ.get("NVSAUG_RAY_TMPDIR"):
            kw["_temp_dir"] = os.environ["NVSAUG_RAY_TMPDIR"]
        ray.init(**kw)
    else:
        ray.init(address=address, log_to_driver=False)
    return True


def _run_ray(jobs, spec_or_renderer, camera, params, address: str, workers: int, batch: int) -> Iterator[dict]:
    import ray

    started = ray_init(address, num_cpus=max(workers, 2))
    actors = []
    try:
        n = workers if workers > 1 else max(1, int(ray.available_resources().get("CPU", 1)))
        Actor = ray.remote(num_cpus=1)(_RenderActor)
        spec_ref = ray.put(spec_or_renderer)
        actors = [Actor.remote(spec_ref, 1) for _ in range(n)]
        todo = _batches(jobs, batch)[::-1]
        running: dict = {}
        free = {i: 0 for i in range(n)}
        while todo or running:
            for i in range(n):
                while todo and free[i] < 2:
                    ref = actors[i].render_batch.remote(todo.pop(), camera, params)
                    running[ref] = i
                    free[i] += 1
            ready, _ = ray.wait(list(running), num_returns=1)
            for ref in ready:
                free[running.pop(ref)] -= 1
                yield from ray.get(ref)
    finally:
        for a in actors:
            ray.kill(a)
        if started:
            ray.shutdown()


# --------------------------------------------------------------------------------------------
# Driver
# --------------------------------------------------------------------------------------------


def _clean_partials(out: Path) -> int:
    """Remove temp files left by a killed run (atomic writes use ``.<name>.*.tmp``)."""
    n = 0
    for sub in ("images", "depth", "accumulation", STATE_DIR):
        d = out / sub
        if d.is_dir():
            for p in d.rglob(".*.tmp"):
                p.unlink(missing_ok=True)
                n += 1
    for p in out.glob(".*.tmp"):
        p.unlink(missing_ok=True)
        n += 1
    return n


def _stem(name: str) -> str:
    return str(Path(name).with_suffix(""))


def main(conf: RenderViewsConfig, out: Path, renderer: RendererSpec | Renderer, poses_csv: Path | None = None,
         source: Path | None = None, posegen=None, structure=None, progress: bool = True) -> Path:
    """Render the poses of ``poses_csv`` (or those posegen makes from ``source``) into dataset ``out``.

    ``renderer`` is a :class:`RendererSpec` (what workers load) or a renderer object (serial or
    picklable). ``posegen`` is a ``PosegenConfig``; ``structure`` a posegen Structure (default: points
    back-projected from the renderer's depth at the source poses). Returns ``out``.
    """
    out = Path(out)
    t0 = time.time()
    if (poses_csv is None) == (posegen is None):
        raise ConfigError("give either poses_csv (--poses) or a posegen config with a source dataset (--from)")
    if posegen is not None and source is None:
        raise ConfigError("posegen needs a source dataset (--from DATASET)")
    src_ds = read_dataset(source, check_images=False) if source is not None else None
    spec = renderer if isinstance(renderer, RendererSpec) else None
    if spec is not None and spec.kind == "mesh" and spec.camera is None and src_ds is not None:
        spec = RendererSpec(spec.kind, spec.path, spec.device, asdict(src_ds.meta.camera))
    local = spec.load() if spec is not None else renderer
    cam_out = local.camera.scaled(conf.width, conf.height)
    state = out / STATE_DIR

    # ---- the plan: which poses, under which arguments -----------------------------------------
    args, args_hash = _plan_args(conf, local, spec, poses_csv, source, posegen, structure)
    prev = _previous_plan(conf, out, state, args_hash)
    if prev is not None:
        plan, plan_extra = read_poses_csv(state / "plan.csv", keep_extra=True)
        posegen_info = prev.get("posegen")
    else:
        plan, plan_extra, posegen_info = _make_plan(poses_csv, source, posegen, structure, spec, local, src_ds)
        if len(plan) == 0:
            raise DatasetError(poses_csv or source, "no poses to render")
        for c in STAT_COLUMNS + ("low_confidence",):
            plan_extra.pop(c, None)  # re-rendering a rendered set recomputes these
        state.mkdir(parents=True, exist_ok=True)
        atomic_write_text(state / "plan.csv", poses_to_csv(plan, plan_extra))
        atomic_write_json(state / "plan.json", {"args_hash": args_hash, "args": args, "posegen": posegen_info,
                                                "poses_file": str(poses_csv) if poses_csv else None})

    # ---- render what is not done ----------------------------------------------------------------
    removed = _clean_partials(out)
    records = _done_records(state / "done", plan.images, args_hash)
    T = plan.matrices()
    params = conf.result_params()
    serial = _workers(conf, spec, local, len(plan) - len(records)) <= 1
    if len(records) < len(plan) and serial and not conf.ray and hasattr(local, "training_views"):
        local.training_views()  # trust's depth maps of the training views: built once, before the render clock
    run = _Run(conf, out, spec or local, local, cam_out, params, args_hash, records, progress, len(plan))
    order = _render_order(len(plan), conf)
    _render_missing(conf, run, order, plan, T, records)
    run.close()
    t_render, t_done, jobs = run.t0, time.time(), run.rendered
    workers_seen, loads = run.workers_seen, run.loads

    # ---- assemble the dataset -------------------------------------------------------------------
    considered, poses, extra, counts = _kept_views(conf, out, order, plan, plan_extra, records)
    prov = _provenance(source, poses_csv, posegen_info, args, spec, local, params, cam_out, counts)
    T_bc = src_ds.meta.T_body_camera if src_ds is not None else DEFAULT_T_BODY_CAMERA
    meta = DatasetMeta(out.name, "nvs", cam_out, T_body_camera=T_bc, provenance=prov)
    write_dataset_files(out, meta, poses, extra)
    atomic_write_json(state / "report.json", {
        "seconds_total": time.time() - t0, "seconds_render": t_done - t_render, "rendered_now": jobs,
        "resumed_from": len(considered) - jobs, "images_per_s": jobs / max(t_done - t_render, 1e-9),
        "workers": workers_seen, "loads_per_worker": loads, "partials_removed": removed, "counts": counts})
    return out


def _plan_args(conf: RenderViewsConfig, local: Renderer, spec: RendererSpec | None, poses_csv: Path | None,
               source: Path | None, posegen, structure) -> tuple[dict, str]:
    """The arguments that define the plan and their hash (``args_hash``: a different hash is a different run)."""
    args = {"render": conf.result_params(), "renderer_digest": local.digest,
            "renderer_kind": spec.kind if spec else type(local).__name__}
    if poses_csv is not None:
        args["poses_sha256"] = file_digest(Path(poses_csv))
    else:
        args["source_poses_sha256"] = file_digest(Path(source) / "poses.csv")
        args["posegen"] = posegen.to_dict()
        args["structure"] = getattr(structure, "digest", None) or "renderer"
        sensors = Path(source) / "sensors.csv"
        if sensors.is_file():   # posegen's seabed comes from its altimeter column
            args["source_sensors_sha256"] = file_digest(sensors)
    return args, stage_digest(args)[:16]


def _previous_plan(conf: RenderViewsConfig, out: Path, state: Path, args_hash: str) -> dict | None:
    """plan.json of an earlier run with the same arguments (to resume), else None after clearing ``out`` for a new
    run; raises when ``out`` holds another run or other files and ``overwrite`` is not set."""
    plan_json = state / "plan.json"
    prev = json.loads(plan_json.read_text()) if plan_json.is_file() else None
    if prev is not None and prev.get("args_hash") != args_hash:
        if not conf.overwrite:
            raise DatasetError(out, "holds a render-views run with different arguments "
                               f"(plan {prev.get('args_hash')} vs {args_hash}); use a new --out or --overwrite")
        prev = None
    if prev is None and out.exists() and any(out.iterdir()):
        if not conf.overwrite and not plan_json.is_file():
            raise DatasetError(out, "exists and is not a render-views output; use a new --out or --overwrite")
        for sub in ("images", "depth", "accumulation", STATE_DIR, "poses.csv", "dataset.json", "splits"):
            p = out / sub
            shutil.rmtree(p) if p.is_dir() else p.unlink(missing_ok=True)
    return prev


def _make_plan(poses_csv: Path | None, source: Path | None, posegen, structure, spec: RendererSpec | None,
               local: Renderer, src_ds) -> tuple[Any, dict, dict | None]:
    """(poses, extra columns, posegen info) of a new plan: read from ``poses_csv`` (with posegen's report beside it),
    or generated by posegen from the source dataset."""
    posegen_info = None
    if poses_csv is not None:
        plan, plan_extra = read_poses_csv(poses_csv, require=("x", "y", "z", "qw", "qx", "qy", "qz"),
                                          keep_extra=True)
        side = Path(poses_csv).with_suffix(".json")  # posegen's report beside its CSV
        if side.is_file():
            try:
                posegen_info = json.loads(side.read_text())
            except json.JSONDecodeError:
                posegen_info = None
    else:
        from nvsaug.posegen.core import altimeter_seabed, generate_poses, load_structure

        st = structure
        if st is None and spec is not None and spec.kind == "mesh":
            st = load_structure(mesh=Path(spec.path))  # the exact geometry being rendered
        elif st is None:
            st = load_structure(src_ds.poses, field=local)
        res = generate_poses(posegen, src_ds.poses, src_ds.meta.camera, st, seabed_hint=altimeter_seabed(src_ds))
        plan, plan_extra = res.poses, res.extra
        posegen_info = {"config": posegen.to_dict(), "counts": res.counts, "structure": st.describe(),
                        **res.info}
    return plan, plan_extra, posegen_info


def _done_records(done_dir: Path, names: list[str], args_hash: str) -> dict[str, dict]:
    """The commit records of the images already rendered under these arguments (unreadable ones count as not done)."""
    records: dict[str, dict] = {}
    for name in names:
        rp = done_dir / f"{name}.json"
        if rp.is_file():
            try:
                rec = json.loads(rp.read_text())
                if rec.get("args_hash") == args_hash:
                    records[name] = rec
            except json.JSONDecodeError:
                pass
    return records


def _render_missing(conf: RenderViewsConfig, run: _Run, order: list[int], plan, T: np.ndarray, records: dict) -> None:
    """Render the views of ``order`` that have no record (``T``: their world poses): all of them, or with ``keep``
    until enough pass."""
    if conf.keep is None:
        run.render([(i, plan.images[i], T[i].tolist()) for i in order if plan.images[i] not in records])
    else:  # rounds sized by the pass rate so far, until `keep` views pass or the plan is spent
        while True:
            _, passed = _cutoff(order, plan.images, records, conf.keep)
            todo = [i for i in order if plan.images[i] not in records]
            if passed >= conf.keep or not todo:
                break
            done = len(order) - len(todo)
            rate = max(passed / done, 0.2) if done else 1.0
            n = int(np.ceil((conf.keep - passed) / rate))
            run.render([(i, plan.images[i], T[i].tolist()) for i in todo[:max(n, conf.batch)]])


def _kept_views(conf: RenderViewsConfig, out: Path, order: list[int], plan, plan_extra: dict,
                records: dict) -> tuple[list[int], Any, dict, dict]:
    """(views that count, poses and extra columns of the kept ones, counts); raises when renders are missing or
    none was kept."""
    upto, passed = _cutoff(order, plan.images, records, conf.keep) if conf.keep else (len(order), None)
    considered = sorted(order[:upto])  # the views that count: all, or the rendered prefix up to the keep-th pass
    missing = [plan.images[i] for i in considered if plan.images[i] not in records]
    if missing:
        raise NvsaugError(f"{len(missing)} renders missing after the run (first {missing[0]}); rerun to finish")
    kept = [i for i in considered if records[plan.images[i]]["kept"]]
    low = [plan.images[i] for i in considered if records[plan.images[i]]["low_confidence"]]
    poses = plan.subset(np.array(kept, dtype=int))
    extra = {k: [plan_extra[k][i] for i in kept] for k in plan_extra}
    for k in STAT_COLUMNS:
        extra[k] = [_fmt(records[plan.images[i]].get(k, float("nan"))) for i in kept]  # older records lack floater
    if conf.low_confidence == "flag":
        extra["low_confidence"] = [int(records[plan.images[i]]["low_confidence"]) for i in kept]
    counts = {"planned": len(plan), "rendered": len(considered), "written": len(kept), "low_confidence": len(low),
              "dropped_low_confidence": len(considered) - len(kept),
              "flagged_low_confidence": len(low) if conf.low_confidence == "flag" else 0,
              "wanted": conf.keep, "passed": passed if conf.keep else len(considered) - len(low),
              "by_depth_offset": _by_offset(plan_extra, considered, plan.images, records)}
    if not kept:
        raise DatasetError(out, f"every render was below --min-confidence {conf.min_confidence} ({counts}); "
                           "lower it or check the field and poses")
    return considered, poses, extra, counts


def _provenance(source: Path | None, poses_csv: Path | None, posegen_info: dict | None, args: dict,
                spec: RendererSpec | None, local: Renderer, params: dict, cam_out: Camera, counts: dict) -> dict:
    """The output dataset's provenance: inputs, renderer, render settings, counts and what the products hold."""
    return {
        "source_dataset": str(source) if source is not None else (posegen_info or {}).get("source_dataset"),
        "renderer": {"kind": args["renderer_kind"], "path": spec.path if spec else None, "digest": local.digest},
        "field_digest": local.digest,
        "poses_file": str(poses_csv) if poses_csv is not None else None,
        "posegen": posegen_info,
        "render": {**params, "intrinsics": "source camera scaled to the output size (Camera.scaled)",
                   # the renders carry the source lens (rays through Camera.pixel_to_normalized), as the real frames do
                   "lens_model": cam_out.model if cam_out.distorted else "PINHOLE",
                   "images_undistorted": not cam_out.distorted},
        "counts": counts,
        "products": {"depth": "depth/<stem>.png uint16 millimetres along camera z, 0 = none",
                     "accumulation": "accumulation/<stem>.png uint8 opacity x 255",
                     "confidence": "poses.csv columns confidence, accumulation, depth_spread",
                     "trust": "poses.csv columns trust (0-1; nvsaug.render.trust), support, unsupported (share "
                              "of the image that is unconfirmed surface), observed (share confirmed by the "
                              "training views), floater (share of unsupported near pixels)"},
    }


def _fmt(v: float) -> str:
    return "nan" if v is None or not np.isfinite(v) else f"{float(v):.6g}"


def _render_order(n: int, conf: RenderViewsConfig) -> list[int]:
    """Plan order, or with ``keep`` a seeded permutation (the views kept are a uniform draw of the plan)."""
    if conf.keep is None:
        return list(range(n))
    return [int(i) for i in np.random.default_rng(conf.order_seed).permutation(n)]


def _cutoff(order: list[int], names: list[str], records: dict, keep: int) -> tuple[int, int]:
    """(length of the rendered prefix of ``order`` that holds the first ``keep`` passing views, passes in it); the
    prefix stops at the first view not rendered yet."""
    passed = 0
    for k, i in enumerate(order):
        rec = records.get(names[i])
        if rec is None:
            return k, passed
        passed += not rec["low_confidence"]
        if passed >= keep:
            return k + 1, passed
    return len(order), passed


def _by_offset(extra: dict, idx: list[int], names: list[str], records: dict) -> dict:
    """Rendered and passed views per posegen depth offset (when the plan has that column)."""
    offs = extra.get("depth_offset")
    if not offs:
        return {}
    out: dict[str, dict] = {}
    for i in idx:
        d = out.setdefault(str(offs[i]), {"rendered": 0, "passed": 0})
        d["rendered"] += 1
        d["passed"] += int(not records[names[i]]["low_confidence"])
    return dict(sorted(out.items(), key=lambda kv: float(kv[0]) if kv[0] not in ("", "nan") else np.inf))


class _Run:
    """Renders jobs through the configured executor and commits each result (files, then its record)."""

    def __init__(self, conf, out, spec_or_local, local, camera, params, args_hash, records, progress, total):
        from tqdm import tqdm

        self.conf, self.out, self.spec, self.local, self.camera, self.params = conf, out, spec_or_local, local, \
            camera, params
        self.args_hash, self.records, self.rendered = args_hash, records, 0
        self.workers_seen: dict[str, int] = {}
        self.loads: dict[str, int] = {}
        self.t0 = time.time()
        self.bar = tqdm(total=conf.keep or total, initial=0 if conf.keep else len(records), unit="img",
                        desc="render-views" + (" (views passing)" if conf.keep else ""), disable=not progress)

    def _executor(self, jobs):
        c = self.conf
        if c.ray:
            return _run_ray(jobs, self.spec, self.camera, self.params, c.ray, c.workers, c.batch)
        workers = _workers(c, self.spec, self.local, len(jobs))
        if workers > 1:
            return _run_processes(jobs, self.spec, self.camera, self.params, workers, c.batch)
        return _run_serial(jobs, self.local, self.camera, self.params)

    def render(self, jobs: list) -> None:
        if not jobs:
            return
        c, out = self.conf, self.out
        for r in self._executor(jobs):
            name = r["name"]
            low = bool(r["confidence"] < c.min_confidence or r["trust"] < c.min_trust)
            keep = not low or c.low_confidence == "flag"
            if keep:
                stem = _stem(name)
                atomic_write_bytes(confined_path(out, f"depth/{stem}.png"), r["depth"])
                atomic_write_bytes(confined_path(out, f"accumulation/{stem}.png"), r["acc"])
                atomic_write_bytes(confined_path(out, f"images/{name}"), r["rgb"])
            rec = {"args_hash": self.args_hash, "name": name, "kept": bool(keep), "low_confidence": low,
                   **{k: r[k] for k in STAT_COLUMNS}}
            atomic_write_json(confined_path(out / STATE_DIR / "done", f"{name}.json"), rec)
            self.records[name] = rec
            self.rendered += 1
            self.workers_seen[r["worker"]] = self.workers_seen.get(r["worker"], 0) + 1
            self.loads[r["worker"]] = r.get("loads", 1)
            self.bar.update(1 if c.keep is None else int(not low))

    def close(self) -> None:
        self.bar.close()


def run(conf, out: Path | str, renderer, poses_csv: Path | None = None, source: Path | None = None,
                 posegen=None, points: Path | None = None, structure_mesh: Path | None = None,
                 voxel: float | None = None, progress: bool = True) -> Path:
    """Render ``poses_csv`` (or posegen's poses of ``source``) through ``renderer`` (a RendererSpec) into ``out``.

    Resumable: an interrupted run continues from its staging folder (per-image records)."""
    from dataclasses import replace

    from nvsaug import stage

    source = Path(source) if source is not None else None
    config = {"render": conf.result_params(), "renderer": renderer.kind,
              "posegen": posegen.to_dict() if posegen is not None else None, "voxel": voxel}
    inputs = {"renderer": renderer.path, "poses": poses_csv,
              "source": [source / "dataset.json", source / "poses.csv"] + (
                  [source / "sensors.csv"] if (source / "sensors.csv").is_file() else []) if source is not None else None,
              "points": points, "structure_mesh": structure_mesh}

    def build(dst: Path) -> None:
        structure = None
        if points is not None or structure_mesh is not None:
            from nvsaug.posegen.core import load_structure

            structure = load_structure(points=points, mesh=structure_mesh, voxel=voxel)
        main(replace(conf, overwrite=False), dst, renderer, poses_csv=poses_csv, source=source, posegen=posegen,
             structure=structure, progress=progress)

    return stage.run("render-views", out, config, inputs, build, overwrite=conf.overwrite, resumable=True)
