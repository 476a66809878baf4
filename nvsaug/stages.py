"""Stage functions, hloc-style ``main(conf, inputs…, out) -> out``, under the one stage runtime.

The commands and ``make demo`` call these. Each declares its config and input paths to
:func:`nvsaug.stage.run`, which skips a finished run with the same fingerprint (config + input
content), builds in a staging folder with a marker written last, and applies the one ``overwrite``
rule. synth, ingest and recon keep their own step caches and are called directly.
"""

from __future__ import annotations

from dataclasses import asdict, replace
from pathlib import Path
from typing import Any, Sequence

from nvsaug import stage


def train_field(conf, recon: Path | str, out: Path | str, resume: bool = False, overwrite: bool = False,
                progress: bool = True) -> Path:
    """Train a field on RECON (or a dataset) into ``out``; → ``out``. Skips when ``out`` is this run.

    ``resume`` continues training in ``out`` itself (from its latest checkpoint)."""
    from nvsaug.render.api import train_field as _train
    from nvsaug.render.trainer import find_inputs

    ds_root, ply = find_inputs(Path(recon))
    config = {k: v for k, v in conf.to_dict().items() if k not in ("threads",)}
    inputs = {"dataset": ds_root, "points": ply}
    out = Path(out)
    if resume:
        fp = stage.fingerprint(config, inputs)
        if not stage.is_finished(out, fp):
            (out / stage.MARKER).unlink(missing_ok=True)
            _train(conf, Path(recon), out, resume=True, progress=progress)
            stage.mark(out, "train-field", fp, config, inputs)
        return out
    return stage.run("train-field", out, config, inputs,
                     lambda dst: _train(conf, Path(recon), dst, progress=progress), overwrite=overwrite)


def render_views(conf, out: Path | str, renderer, poses_csv: Path | None = None, source: Path | None = None,
                 posegen=None, points: Path | None = None, structure_mesh: Path | None = None,
                 voxel: float | None = None, progress: bool = True) -> Path:
    """Render ``poses_csv`` (or posegen's poses of ``source``) through ``renderer`` (a RendererSpec) into ``out``.

    Resumable: an interrupted run continues from its staging folder (per-image records)."""
    from nvsaug.augment.render_views import main

    source = Path(source) if source is not None else None
    config = {"render": conf.result_params(), "renderer": renderer.kind,
              "posegen": posegen.to_dict() if posegen is not None else None, "voxel": voxel}
    inputs = {"renderer": renderer.path, "poses": poses_csv,
              "source": [source / "dataset.json", source / "poses.csv"] if source is not None else None,
              "points": points, "structure_mesh": structure_mesh}

    def build(dst: Path) -> None:
        structure = None
        if points is not None or structure_mesh is not None:
            from nvsaug.posegen.core import load_structure

            structure = load_structure(points=points, mesh=structure_mesh, voxel=voxel)
        main(replace(conf, overwrite=False), dst, renderer, poses_csv=poses_csv, source=source, posegen=posegen,
             structure=structure, progress=progress)

    return stage.run("render-views", out, config, inputs, build, overwrite=conf.overwrite, resumable=True)


def merge(conf, datasets: Sequence[Path | str], out: Path | str) -> Path:
    """Merge ``datasets`` into ``out``; → ``out``."""
    from nvsaug.augment.merge import merge as _merge

    config = {k: v for k, v in asdict(conf).items() if k != "overwrite"}
    return stage.run("merge", out, config, {"datasets": [Path(d) for d in datasets]},
                     lambda dst: _merge(list(datasets), dst, replace(conf, overwrite=False, name=conf.name or Path(out).name)),
                     overwrite=conf.overwrite)


def qa(conf, datasets: Sequence[Path | str], out: Path | str, recon: Path | str | None = None,
       field: Any = None, overwrite: bool = False) -> Path:
    """QA report of ``datasets`` into ``out``; → ``out`` (``report.html`` inside). ``conf.force`` rebuilds."""
    from nvsaug.qa.report import main

    config = {k: v for k, v in conf.to_dict().items() if k != "force"}
    inputs = {"datasets": [Path(d) for d in datasets], "field": field,
              "recon": None if recon is None else [Path(recon) / n for n in
                                                   ("report.json", "alignment.json", "points3D.ply", "dataset")],
              "lpips": conf.lpips_weights}
    return stage.run("qa", out, config, inputs,
                     lambda dst: main(replace(conf, force=True), datasets, dst, recon=recon, field=field),
                     overwrite=overwrite or conf.force, force=conf.force)
