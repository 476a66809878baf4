"""Print the ingest summary (the same facts as ``ingest_report.json``) as rich tables."""

from __future__ import annotations


def _short(source: str) -> str:
    """``/path/run.bag:/topic`` → ``/topic``; ``/path/usbl.csv`` → ``usbl.csv``."""
    if ":" in source:
        return source.rsplit(":", 1)[1]
    return source.rstrip("/").rsplit("/", 1)[-1]


def print_report(rep: dict, console=None) -> None:
    from rich.console import Console
    from rich.table import Table

    console = console or Console()
    fr = rep["frames"]
    t = Table(title=f"ingest {rep['source']['input']} → {rep['out']}", show_header=True)
    t.add_column("frames")
    t.add_column("count", justify="right")
    t.add_row("read", str(fr["read"]))
    t.add_row("kept", f"[bold]{fr['kept']}[/bold]")
    for reason, n in sorted(fr["dropped"].items()):
        t.add_row(f"dropped: {reason}", str(n))
    t.add_row("not selected by rate", str(fr["not_selected_by_rate"]))
    t.add_row("rate windows without a usable frame", str(fr["rate_windows_without_frame"]))
    for k, n in sorted(fr.get("notes", {}).items()):
        t.add_row(f"note: {k}", str(n))
    console.print(t)

    s = Table(title="sensors", show_header=True)
    for c in ("sensor", "source", "read", "used", "rate Hz", "skipped / notes"):
        s.add_column(c)
    cam = rep["camera_stream"]
    s.add_row("camera", _short(cam["source"]), str(cam["read"]), str(fr["kept"]), f"{cam['rate_hz']:.2f}", "")
    for name, d in rep["sensors"].items():
        extra = ", ".join(f"{k} {v}" for k, v in {**d["skipped"], **d["notes"]}.items())
        s.add_row(name, _short(d["source"]), str(d["read"]), str(d["used"]), f"{d['rate_hz']:.2f}", extra)
    console.print(s)
    o = rep["usbl_outliers"]
    span = rep["time_span"]
    console.print(f"USBL outliers rejected: [bold]{o['rejected']}[/bold] (gate {o['gate_m']:.2f} m, robust σ "
                  f"{o['sigma_m']:.3f} m) · run span {span['run_s']:.1f} s · kept span {span['kept_s']:.1f} s")
    ex = rep.get("extrinsics")
    if ex:
        chain = f" ({' → '.join(ex['chain'])})" if ex.get("chain") else ""
        la = ", ".join(f"{v:+.3f}" for v in ex["lever_arm_m"])
        pos = f"; position fixes at {ex['position_frame']} ({ex['position_source']})" if ex.get("position_frame") else ""
        console.print(f"camera mounting from [bold]{ex['source']}[/bold]{chain}: lever arm camera − position fix "
                      f"= ({la}) m in the body frame (x fwd, y left, z up){pos}")
    src = rep["source"]
    if src.get("geo_origin"):
        o = src["geo_origin"]
        console.print(f"NavSatFix → local ENU, origin lat {o[0]:.7f}°, lon {o[1]:.7f}°, alt {o[2]:.2f} m "
                      f"({src.get('geo_origin_from')})")
    m = rep.get("mask")
    if m:
        where = m["file"] or "none written"
        how = f"from {m['source']}" if m["method"] == "file" else f"detected on {m.get('frames_used', 0)} frames"
        console.print(f"static-overlay mask ({how}): [bold]{m['masked_share']:.1%}[/bold] of the image masked → {where}"
                      + (f" ({m['note']})" if m.get("note") else ""))
    for w in rep.get("warnings", []):
        console.print(f"[yellow]warning:[/yellow] {w}")
