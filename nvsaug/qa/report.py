"""``nvsaug qa``: the dataset QA report (report.html + report.json + plots/*.png).

Library entry :func:`main`. Every section is optional: without ``recon`` there is no registration
section, without ``field`` no fidelity; each missing part is said in the report, not guessed.
"""

from __future__ import annotations

import base64
import datetime as _dt
import json
import re
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from nvsaug.errors import ConfigError
from nvsaug import __version__
from nvsaug.files import atomic_write_json, atomic_write_text
from nvsaug.qa import analysis as A
from nvsaug.qa import plots as P
from nvsaug.qa.config import QAConfig
from nvsaug.qa.inputs import load_qa_dataset, load_recon, load_renderer

REPORT_FORMAT = 1


def _strip_private(o: Any) -> Any:
    """Drop ``_``-prefixed keys (plot arrays) and make numbers JSON-safe (NaN/inf → None)."""
    if isinstance(o, dict):
        return {k: _strip_private(v) for k, v in o.items() if not (isinstance(k, str) and k.startswith("_"))}
    if isinstance(o, (list, tuple)):
        return [_strip_private(v) for v in o]
    if isinstance(o, (np.floating, float)):
        f = float(o)
        return f if np.isfinite(f) else None
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.ndarray):
        return _strip_private(o.tolist())
    if isinstance(o, set):
        return sorted(o)
    return o




def main(conf: QAConfig, datasets: Sequence[Path | str], out: Path | str, recon: Path | str | None = None,
         field: Any = None) -> Path:
    """Write ``out/report.html``, ``out/report.json`` and ``out/plots/*.png``; return the HTML path.

    ``field`` is a field path (loaded with ``nvsaug.render.api.load_field``) or an object with
    ``.render(T_wc, camera)``. Always computes; :func:`run` is the stage (skip a finished run, staging, marker).
    """
    out = Path(out)
    if not datasets:
        raise ConfigError("nvsaug qa: give at least one DATASET folder")
    html_path, json_path = out / "report.html", out / "report.json"
    plots_dir = out / "plots"
    plots_dir.mkdir(parents=True, exist_ok=True)
    for old in plots_dir.glob("*.png"):
        old.unlink()

    dsets = _load_datasets(datasets)
    rec = load_recon(recon) if recon is not None else None
    renderer = load_renderer(field)
    lpips_fn, lpips_note = _load_lpips(conf)

    cov = A.coverage(dsets, rec, renderer, conf)
    reg = A.registration(rec, dsets, conf)
    fid = A.fidelity(renderer, dsets, conf, lpips_fn, lpips_note)
    stats = A.image_statistics(dsets, conf)
    fl = A.flags(dsets, stats, fid, renderer, conf)
    ver = A.verdict(cov, reg, fid, stats, fl, conf)

    # ---- plots (relative paths under out/)
    def rel(p: Path) -> str:
        return p.relative_to(out).as_posix()

    plots = _section_plots(cov, reg, fid, stats, plots_dir, conf, rel)
    ds_rows = _dataset_rows(dsets, stats, plots_dir, conf, rel)

    inputs = {"datasets": [str(Path(d)) for d in datasets], "recon": str(recon) if recon is not None else None,
              "field": (str(field) if not hasattr(field, "render") else f"<{type(field).__name__}>")
              if field is not None else None, "lpips_weights": conf.lpips_weights}
    report = {
        "format": REPORT_FORMAT, "tool_version": __version__,
        "generated": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "inputs": inputs, "verdict": ver, "datasets": ds_rows, "coverage": cov, "registration": reg,
        "fidelity": fid, "image_statistics": stats, "flags": fl, "plots": plots, "config": conf.to_dict(),
    }
    clean = _strip_private(report)
    html = render_html(clean, out, conf)
    atomic_write_text(html_path, html)
    atomic_write_json(json_path, clean)
    return html_path


def _load_datasets(datasets: Sequence[Path | str]) -> list:
    """Load each dataset for QA; a repeated label gets a ``#2``, ``#3``… suffix so every label is unique."""
    dsets = []
    labels: set[str] = set()
    for d in datasets:
        q = load_qa_dataset(d)
        base, k = q.label, 2
        while q.label in labels:
            q.label = f"{base}#{k}"
            k += 1
        labels.add(q.label)
        dsets.append(q)
    return dsets


def _load_lpips(conf: QAConfig) -> tuple[Any, str]:
    """(LPIPS metric or None, the note the report shows about it): computed only with ``conf.lpips_weights``."""
    lpips_fn, lpips_note = None, "not computed: no weights (--lpips-weights FILE)"
    if conf.lpips_weights:
        from nvsaug.qa.lpips import LPIPS

        lpips_fn = LPIPS(conf.lpips_weights)
        lpips_note = f"computed ({lpips_fn.backbone}, weights {conf.lpips_weights})"
    return lpips_fn, lpips_note


def _section_plots(cov: dict, reg: dict, fid: dict, stats: dict, plots_dir: Path, conf: QAConfig,
                   rel) -> dict[str, str | None]:
    """Draw the section plots into ``plots_dir``; return their paths (``rel``: relative to out/) by name."""
    dpi = conf.plot_dpi
    plots: dict[str, str | None] = {}
    plots["coverage"] = rel(P.coverage_views(cov, plots_dir / "coverage_positions.png", dpi))
    plots["view_dirs"] = rel(P.view_directions(cov, plots_dir / "view_directions.png", dpi))
    plots["depth_hist"] = rel(P.histograms({k: (v["_pos"][:, 2] * -1, v["kind"]) for k, v in cov["datasets"].items()},
                                           "depth −z (m)", "camera depth", plots_dir / "depth_hist.png", dpi))
    if cov["standoff_source"]:
        plots["standoff_hist"] = rel(P.histograms({k: (v["_standoff"], v["kind"]) for k, v in cov["datasets"].items()},
                                                  "standoff distance to the structure (m)",
                                                  f"standoff ({cov['standoff_source']})",
                                                  plots_dir / "standoff_hist.png", dpi))
    else:
        plots["standoff_hist"] = None
    if cov.get("structure"):
        plots["structure"] = rel(P.structure_seen(cov["structure"], plots_dir / "structure_seen.png", dpi))
    if reg.get("available") and reg["residuals"].get("available"):
        plots["residuals"] = rel(P.residuals(reg["residuals"], plots_dir / "residuals.png", dpi))
    if fid.get("available"):
        plots["fidelity"] = rel(P.fidelity_plot(fid, plots_dir / "fidelity.png", dpi))
        for k, e in fid["_keep"].items():
            plots[f"thumb_{k}"] = rel(P.triptych(e["real"], e["rgb"], plots_dir / f"fidelity_{k}.png",
                                                 conf.thumb_width))
    plots["stats"] = rel(P.image_stats_plot(stats, plots_dir / "image_stats.png", dpi))
    return plots


def _dataset_rows(dsets: list, stats: dict, plots_dir: Path, conf: QAConfig, rel) -> list[dict]:
    """One report row per dataset (kind, count, camera, stats columns), drawing its gallery and mask plots."""
    ds_rows = []
    for q in dsets:
        gal = stats["datasets"][q.label]["_gallery"]
        safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", q.label)
        gpath = rel(P.gallery(gal, plots_dir / f"gallery_{safe}.png", 160)) if gal else None
        c = q.ds.meta.camera
        ds_rows.append({"label": q.label, "kind": q.kind, "count": len(q.names), "path": str(q.ds.root),
                        "camera": f"{c.width}×{c.height}, fx {c.fx:.1f}", "stats_columns": dict(q.stats_source),
                        "gallery": gpath, "mask": _mask_row(q, plots_dir / f"mask_{safe}.png", conf, rel)})
    return ds_rows


def _mask_row(q, path: Path, conf: QAConfig, rel) -> dict | None:
    """The dataset's static-overlay mask (:mod:`nvsaug.mask`): masked share, source and a plot; None without one."""
    from nvsaug.mask import MASK_NAME, read_dataset_mask

    c = q.ds.meta.camera
    keep = read_dataset_mask(q.ds.root, c.width, c.height)
    if keep is None:
        return None
    src = q.ds.meta.provenance.get("mask", {})
    img = q.ds.load_image(q.names[len(q.names) // 2]) if q.names else np.zeros((c.height, c.width, 3), np.uint8)
    return {"file": MASK_NAME, "masked_share": float(1.0 - keep.mean()), "method": src.get("method", "file"),
            "source": src.get("source"), "plot": rel(P.mask_overlay(img, keep, path, 2 * conf.thumb_width))}


def _fmt(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not np.isfinite(v):
            return "—"
        a = abs(v)
        if a != 0 and (a >= 1e5 or a < 1e-3):
            return f"{v:.3g}"
        return f"{v:.3f}" if a < 10 else f"{v:.2f}" if a < 1000 else f"{v:.0f}"
    return str(v)


def _pct(v) -> str:
    return "—" if v is None else f"{100 * float(v):.1f}%"


def _cls(status: str) -> str:
    return {"pass": "pass", "warn": "warn", "fail": "fail"}.get(status, "nc")


def render_html(rep: dict, out: Path, conf: QAConfig) -> str:
    import jinja2

    from nvsaug.qa.template import REPORT_HTML

    def img(relpath: str | None) -> str:
        if relpath is None:
            return ""
        if conf.embed_images:
            return "data:image/png;base64," + base64.b64encode((out / relpath).read_bytes()).decode("ascii")
        return relpath

    env = jinja2.Environment(autoescape=True, undefined=jinja2.StrictUndefined)
    tpl = env.from_string(REPORT_HTML)
    return tpl.render(
        title=", ".join(d["label"] for d in rep["datasets"]), version=rep["tool_version"],
        generated=rep["generated"], inputs=rep["inputs"], verdict=rep["verdict"], datasets=rep["datasets"],
        coverage=rep["coverage"], registration=rep["registration"], fidelity=rep["fidelity"],
        stats=rep["image_statistics"], flags=rep["flags"], plots=rep["plots"], flag_rules=rep["config"]["flags"],
        max_flags=conf.max_flags_listed, config_json=json.dumps(rep["config"], indent=2),
        fmt=_fmt, pct=_pct, cls=_cls, img=img,
    )


def run(conf, datasets: Sequence[Path | str], out: Path | str, recon: Path | str | None = None,
       field: Any = None, overwrite: bool = False) -> Path:
    """The qa stage: report of ``datasets`` into ``out``; → ``out`` (``report.html`` inside). A finished run with the
    same config and input content returns at once; ``overwrite`` replaces an ``out`` made from other inputs."""
    from nvsaug import stage

    config = conf.to_dict()
    inputs = {"datasets": [Path(d) for d in datasets], "field": field,
              "recon": None if recon is None else [Path(recon) / n for n in
                                                   ("report.json", "alignment.json", "points3D.ply", "dataset")],
              "lpips": conf.lpips_weights}
    return stage.run("qa", out, config, inputs,
                     lambda dst: main(conf, datasets, dst, recon=recon, field=field), overwrite=overwrite)
