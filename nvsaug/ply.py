"""The one PLY point reader and writer (vertex ``x, y, z`` and optional ``red, green, blue``).

:func:`read_ply` reads ASCII and binary (little / big endian) files; a file that is not a PLY, lacks
``x, y, z`` or is truncated raises :class:`nvsaug.dataset.DatasetError` naming it. :func:`write_ply`
writes binary little-endian float32 positions (+ uint8 colours) atomically.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nvsaug.dataset import DatasetError
from nvsaug.files import atomic_write_bytes

_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
          "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
          "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def read_ply(path: Path | str) -> tuple[np.ndarray, np.ndarray | None]:
    """``(xyz (N, 3) float64, rgb (N, 3) uint8 or None)`` of a PLY's vertex element."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "PLY file not found")
    data = path.read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise DatasetError(path, "not a PLY file (no 'ply' magic / 'end_header')")
    nl = data.find(b"\n", end)
    header = data[:nl].decode("ascii", "replace").splitlines()
    body = data[nl + 1:]
    fmt, elements, cur = None, [], None
    for ln in header:
        t = ln.split()
        if not t:
            continue
        if t[0] == "format" and len(t) > 1:
            fmt = t[1]
        elif t[0] == "element" and len(t) > 2:
            try:
                cur = {"name": t[1], "count": int(t[2]), "props": []}
            except ValueError:
                raise DatasetError(path, f"bad element line {ln!r}") from None
            elements.append(cur)
        elif t[0] == "property" and cur is not None and len(t) > 2:
            cur["props"].append(("list", t[2]) if t[1] == "list" else (t[2], t[1]))
    vert = next((e for e in elements if e["name"] == "vertex"), None)
    if vert is None:
        raise DatasetError(path, "no 'vertex' element")
    names = [p[0] for p in vert["props"]]
    if not {"x", "y", "z"} <= set(names) or any(p[0] == "list" for p in vert["props"]):
        raise DatasetError(path, f"vertex needs scalar properties x, y, z; has {names}")
    if any(t not in _TYPES for _, t in vert["props"]):
        raise DatasetError(path, f"unknown property type in {vert['props']}")
    colour = all(c in names for c in ("red", "green", "blue"))
    if fmt == "ascii":
        start = sum(e["count"] for e in elements[:elements.index(vert)])
        rows = body.decode("ascii", "replace").splitlines()[start:start + vert["count"]]
        try:
            arr = np.array([[float(v) for v in r.split()[:len(names)]] for r in rows], dtype=np.float64)
        except ValueError:
            raise DatasetError(path, "non-numeric vertex value") from None
        if arr.shape != (vert["count"], len(names)):
            raise DatasetError(path, f"truncated: {len(rows)} of {vert['count']} vertex rows")
        col = {n: arr[:, i] for i, n in enumerate(names)}
    else:
        endian = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(fmt)
        if endian is None:
            raise DatasetError(path, f"unknown PLY format {fmt!r}")
        if elements[0] is not vert:
            raise DatasetError(path, "vertex element is not first; unsupported binary layout")
        dt = np.dtype([(n, endian + _TYPES[t]) for n, t in vert["props"]])
        if len(body) < dt.itemsize * vert["count"]:
            raise DatasetError(path, f"truncated ({len(body)} bytes for {vert['count']} vertices)")
        col = np.frombuffer(body, dtype=dt, count=vert["count"])
    xyz = np.stack([col["x"], col["y"], col["z"]], axis=1).astype(np.float64).reshape(-1, 3)
    rgb = np.stack([col["red"], col["green"], col["blue"]], axis=1).astype(np.uint8) if colour else None
    return xyz, rgb


def ply_bytes(xyz: np.ndarray, rgb: np.ndarray | None = None, comment: str | None = None) -> bytes:
    """Binary little-endian PLY of float32 ``xyz`` (N, 3) and optional uint8 ``rgb`` (N, 3)."""
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    props = "property float x\nproperty float y\nproperty float z\n"
    if rgb is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
        props += "property uchar red\nproperty uchar green\nproperty uchar blue\n"
    head = "ply\nformat binary_little_endian 1.0\n" + (f"comment {comment}\n" if comment else "")
    head += f"element vertex {len(xyz)}\n{props}end_header\n"
    arr = np.zeros(len(xyz), dtype=fields)
    arr["x"], arr["y"], arr["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    if rgb is not None:
        rgb = np.asarray(rgb).reshape(-1, 3)
        arr["red"], arr["green"], arr["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    return head.encode() + arr.tobytes()


def write_ply(path: Path | str, xyz: np.ndarray, rgb: np.ndarray | None = None, comment: str | None = None) -> Path:
    return atomic_write_bytes(path, ply_bytes(xyz, rgb, comment))
