"""Read a mapping run stored as a folder of frames + CSV logs (layout in ``docs/run_formats.md`` §2)::

    RUN/frames/<t_ns>.jpg|png   camera.json | camera.yaml (:mod:`.calib`)   usbl.csv (t_ns,x,y[,z])
    altimeter.csv (t_ns,range) | depth.csv (t_ns,depth; metres, positive down; ``--z-from``)
    compass.csv (t_ns,qw,qx,qy,qz)   run.json (optional)

Rows must be in strictly increasing ``t_ns``; a non-number is an error naming file, row and column;
an empty or ``nan`` field is a counted skip of that sample.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Iterator

import numpy as np


from .calib import find_calibration, read_calibration, read_camera_json
from .config import IngestConfig, IngestError
from .streams import FramePayload, FrameSource, RunInput, make_stream

LOGS = {"usbl": ("usbl.csv", ["t_ns", "x", "y"]), "altimeter": ("altimeter.csv", ["t_ns", "range"]),
        "compass": ("compass.csv", ["t_ns", "qw", "qx", "qy", "qz"])}
DEPTH_LOG = ("depth.csv", ["t_ns", "depth"])  # instead of altimeter.csv: metres below the surface (z = −depth)
FRAME_EXTS = {".jpg": "jpg", ".jpeg": "jpg", ".png": "png"}


def is_csv_run(path: Path) -> bool:
    return path.is_dir() and (path / "frames").is_dir()


def read_log(path: Path, columns: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(t_ns (N,), values (N, len(columns)-1)) of a CSV log with the given leading columns."""
    if not path.is_file():
        raise IngestError(f"{path}: log not found; a CSV run needs {', '.join(v[0] for v in LOGS.values())} "
                          f"(columns: {' / '.join(','.join(v[1]) for v in LOGS.values())})")
    with open(path, newline="") as f:
        rd = csv.reader(f)
        header = [h.strip() for h in next(rd, [])]
        missing = [c for c in columns if c not in header]
        if missing:
            raise IngestError(f"{path}, row 0: missing column(s) {missing}; header is {header}, expected "
                              f"{','.join(columns)}")
        idx = [header.index(c) for c in columns]
        ts, vals = [], []
        for r, row in enumerate(rd, start=1):
            if not row or all(not c.strip() for c in row):
                continue
            cells = [(row[i].strip() if i < len(row) else "") for i in idx]
            try:
                ts.append(int(cells[0]))
            except ValueError:
                raise IngestError(f"{path}, row {r}, column 't_ns': expected an integer number of nanoseconds, "
                                  f"got {cells[0]!r}") from None
            v = []
            for c, s in zip(columns[1:], cells[1:]):
                try:
                    v.append(float(s) if s else float("nan"))
                except ValueError:
                    raise IngestError(f"{path}, row {r}, column '{c}': expected a number, got {s!r}") from None
            vals.append(v)
    return np.asarray(ts, dtype=np.int64), np.asarray(vals, dtype=np.float64).reshape(-1, len(columns) - 1)




def read_csv_run(path: Path, conf: IngestConfig, run_meta: dict) -> RunInput:
    warnings: list[str] = []
    fdir = path / "frames"
    names, stamps = [], []
    for p in sorted(fdir.iterdir()):
        ext = p.suffix.lower()
        if p.name.startswith(".") or ext not in FRAME_EXTS:
            warnings.append(f"{p}: ignored (not a .jpg/.png frame)")
            continue
        try:
            stamps.append(int(p.stem))
        except ValueError:
            raise IngestError(f"{p}: frame names must be <t_ns>{ext} (integer nanoseconds); rename the file") from None
        names.append(p)
    if not names:
        raise IngestError(f"{fdir}: no frames (<t_ns>.jpg or <t_ns>.png)")
    t = np.asarray(stamps, dtype=np.int64)
    order = np.argsort(t, kind="stable")
    if np.any(np.diff(t[order]) == 0):
        i = int(np.flatnonzero(np.diff(t[order]) == 0)[0])
        raise IngestError(f"{fdir}: two frames share t_ns {t[order][i]} ({names[order[i]].name}, "
                          f"{names[order[i + 1]].name}); keep one")
    files = [names[i] for i in order]

    def fetch(indices: set[int]) -> Iterator[tuple[int, FramePayload]]:
        for k in sorted(indices):
            p = files[k]
            try:
                data = p.read_bytes()
            except OSError as e:
                yield k, FramePayload("bad", f"cannot read ({e})", str(p))
                continue
            yield k, FramePayload(FRAME_EXTS[p.suffix.lower()], data, str(p))

    frames = FrameSource(str(fdir), t[order], fetch, read=len(files))
    streams = {}
    z_kind = conf.z_source if conf.z_source != "auto" else (
        "depth" if not (path / "altimeter.csv").is_file() and (path / DEPTH_LOG[0]).is_file() else "altimeter")
    logs = dict(LOGS) if z_kind == "altimeter" else {k: (DEPTH_LOG if k == "altimeter" else v) for k, v in LOGS.items()}
    for sensor, (fname, cols) in logs.items():
        ts, vals = read_log(path / fname, cols)
        sensor = "depth" if fname == DEPTH_LOG[0] else sensor
        st = make_stream(sensor, str(path / fname), ts, vals, strict=True, quat_tol=conf.max_quat_norm_error)
        if len(st.t_ns) == 0:
            raise IngestError(f"{path / fname}: no usable {sensor} samples ({st.read} rows, skipped "
                              f"{st.skipped or 'none'})")
        streams["altimeter" if sensor == "depth" else sensor] = st
    camera = None
    if not conf.intrinsics:
        from .images import first_frame_size

        calib = find_calibration(path)
        if calib is None:
            read_camera_json(path / "camera.json")  # raises: not found, with the format
        camera, w = read_calibration(calib, first_frame_size(frames))
        warnings.extend(w)
    return RunInput("csv", str(path), frames, camera, streams["usbl"], streams["altimeter"], streams["compass"],
                    run_meta, {s: str(path / f) for s, (f, _) in logs.items()} | {"image": str(fdir)}
                    | ({"camera_info": str(calib)} if camera is not None else {}), warnings, z_kind=z_kind)
