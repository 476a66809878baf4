"""The one implementation of the dataset layout (``docs/conventions.md``).

::

    <dataset>/
      dataset.json   schema_version, name, kind ("camera" | "nvs"), camera, T_body_camera,
                     world_frame, provenance, count
      images/        PNG (generated) or JPEG (camera), names as in poses.csv
      poses.csv      image,t_ns,x,y,z,qw,qx,qy,qz   camera-to-world ground truth (ENU world, OpenCV camera)
      sensors.csv    optional raw readings at frame times
      splits/        optional train.txt / val.txt / test.txt, one image name per line
      images_mask.png optional static-overlay mask for every image (0 = masked, 255 = use; nvsaug.mask)

Writers write to a temporary name and rename; readers validate and raise :class:`DatasetError`
naming the file, row and column at fault and what was expected.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Iterable

import numpy as np

from nvsaug import __version__
from nvsaug.errors import ConfigError, DatasetError
from nvsaug.files import atomic_write_bytes, atomic_write_json, atomic_write_text, check_name
from nvsaug.geometry import DEFAULT_T_BODY_CAMERA, quat_canonical

SCHEMA_VERSION = 1
POSE_COLUMNS = ["image", "t_ns", "x", "y", "z", "qw", "qx", "qy", "qz"]
KINDS = ("camera", "nvs")
SPLITS = ("train", "val", "test")
QUAT_NORM_TOL = 1e-3




# --------------------------------------------------------------------------------------------
# Metadata
# --------------------------------------------------------------------------------------------


CAMERA_MODELS = ("PINHOLE", "OPENCV", "OPENCV_FISHEYE")


@dataclass
class Camera:
    """A camera in OpenCV's conventions (pixel centres at integer coordinates), one of ``CAMERA_MODELS``:

    * ``PINHOLE``: ``u = fx·x + cx``, ``v = fy·y + cy`` for normalised coordinates ``(x, y) = (X/Z, Y/Z)``;
    * ``OPENCV`` (``distortion = [k1, k2, p1, p2]``, plumb-bob / Brown–Conrady): ``r² = x² + y²``,
      ``x_d = x(1 + k1 r² + k2 r⁴) + 2 p1 x y + p2 (r² + 2x²)``, ``y_d = y(1 + k1 r² + k2 r⁴) + p1 (r² + 2y²) + 2 p2 x y``;
    * ``OPENCV_FISHEYE`` (``distortion = [k1, k2, k3, k4]``, equidistant; ROS ``equidistant``, COLMAP
      ``OPENCV_FISHEYE``, ``cv2.fisheye``): ``θ = atan(r)``, ``θ_d = θ(1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)``,
      ``(x_d, y_d) = (θ_d / r)·(x, y)``;

    then ``u = fx·x_d + cx``, ``v = fy·y_d + cy``. :meth:`pixel_to_normalized` and :meth:`normalized_to_pixel` are
    the one implementation of these maps (rays of the field, trust's projections, QA's undistortion).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    model: str = "PINHOLE"

    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def is_fisheye(self) -> bool:
        return self.model == "OPENCV_FISHEYE"

    @property
    def distorted(self) -> bool:
        return any(abs(float(v)) > 0 for v in self.distortion)

    def _dist(self) -> np.ndarray:
        return np.asarray((list(self.distortion) + [0.0] * 4)[:4], dtype=np.float64)

    def pixel_to_normalized(self, u, v) -> tuple[np.ndarray, np.ndarray]:
        """Normalised coordinates ``(X/Z, Y/Z)`` of the rays through pixels ``(u, v)`` (any equal shapes)."""
        u = np.asarray(u, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        if not self.distorted:
            return (u - self.cx) / self.fx, (v - self.cy) / self.fy
        import cv2

        pts = np.stack([u.ravel(), v.ravel()], -1)[:, None, :]
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)   # OpenCV's default 5 steps leave
        if self.is_fisheye:                                                  # ~0.05 px at a strong lens's corners
            und = cv2.fisheye.undistortPoints(pts, self.K(), self._dist().reshape(4, 1), criteria=crit).reshape(-1, 2)
        else:
            und = cv2.undistortPoints(pts, self.K(), self._dist(), R=None, P=None, criteria=crit).reshape(-1, 2)
        return und[:, 0].reshape(u.shape), und[:, 1].reshape(u.shape)

    def normalized_to_pixel(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Pixels ``(u, v)`` of normalised coordinates ``(X/Z, Y/Z)`` (the class doc's distortion, then ``K``)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        k1, k2, k3, k4 = self._dist()
        if not self.distorted:
            xd, yd = x, y
        elif self.is_fisheye:
            r = np.hypot(x, y)
            thd = self.fisheye_theta_d(np.arctan(r))
            s = np.where(r > 1e-12, thd / np.maximum(r, 1e-12), 1.0)
            xd, yd = x * s, y * s
        else:
            p1, p2 = k3, k4
            r2 = x * x + y * y
            rad = 1 + k1 * r2 + k2 * r2 * r2
            xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return self.fx * xd + self.cx, self.fy * yd + self.cy

    def fisheye_theta_d(self, theta):
        """The equidistant map ``θ_d = θ(1 + k1θ² + k2θ⁴ + k3θ⁶ + k4θ⁸)`` of this camera's ``[k1..k4]``."""
        k1, k2, k3, k4 = self._dist()
        t2 = np.asarray(theta, dtype=np.float64) ** 2
        return theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))

    def covering_pinhole(self) -> "Camera":
        """A PINHOLE camera of the same size whose image covers every ray of this one (its border pixels'
        normalised extent; a fisheye's at most ±80° off the axis): for frustum tests that project with ``K``."""
        if not self.distorted:
            return self
        W, H = self.width, self.height
        t = np.linspace(0.0, 1.0, 64)
        u = np.concatenate([t * (W - 1), t * (W - 1), np.zeros_like(t), np.full_like(t, W - 1)])
        v = np.concatenate([np.zeros_like(t), np.full_like(t, H - 1), t * (H - 1), t * (H - 1)])
        x, y = self.pixel_to_normalized(u + 0.5 * np.sign(u - self.cx), v + 0.5 * np.sign(v - self.cy))  # outer edges
        lim = np.tan(np.radians(80.0))
        x0, x1 = max(float(x.min()), -lim), min(float(x.max()), lim)
        y0, y1 = max(float(y.min()), -lim), min(float(y.max()), lim)
        fx, fy = (W - 1) / max(x1 - x0, 1e-9), (H - 1) / max(y1 - y0, 1e-9)
        return Camera(W, H, fx, fy, -x0 * fx, -y0 * fy, [0.0] * 4, "PINHOLE")

    def scaled(self, width: int, height: int) -> "Camera":
        """Intrinsics for the image resized to ``width × height`` (pixel-centre convention)."""
        sx, sy = width / self.width, height / self.height
        return Camera(
            width, height, self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5,
            list(self.distortion), self.model,
        )

    @staticmethod
    def from_dict(d: dict, path: Path | str = "dataset.json") -> "Camera":
        try:
            cam = Camera(
                width=int(d["width"]), height=int(d["height"]), fx=float(d["fx"]), fy=float(d["fy"]),
                cx=float(d["cx"]), cy=float(d["cy"]),
                distortion=[float(v) for v in d.get("distortion", [0, 0, 0, 0])],
                model=str(d.get("model", "PINHOLE")),
            )
        except KeyError as e:
            raise DatasetError(path, f"camera is missing '{e.args[0]}' (need width, height, fx, fy, cx, cy)",
                               column=f"camera.{e.args[0]}") from None
        except (TypeError, ValueError) as e:
            raise DatasetError(path, f"camera has a non-numeric value ({e})", column="camera") from None
        if cam.width <= 0 or cam.height <= 0 or cam.fx <= 0 or cam.fy <= 0:
            raise DatasetError(path, f"camera needs positive width, height, fx, fy; got {asdict(cam)}",
                               column="camera")
        if cam.model not in CAMERA_MODELS:
            raise DatasetError(path, f"camera model {cam.model!r} is not supported; use one of {', '.join(CAMERA_MODELS)} "
                               "(OPENCV: distortion [k1, k2, p1, p2]; OPENCV_FISHEYE: [k1, k2, k3, k4])",
                               column="camera.model")
        if len(cam.distortion) != 4 or not all(np.isfinite(cam.distortion)):
            raise DatasetError(path, f"camera distortion must be 4 finite numbers, got {cam.distortion}",
                               column="camera.distortion")
        return cam


@dataclass
class DatasetMeta:
    name: str
    kind: str
    camera: Camera
    T_body_camera: np.ndarray = field(default_factory=lambda: DEFAULT_T_BODY_CAMERA.copy())
    world_frame: str = "ENU"
    provenance: dict = field(default_factory=dict)
    count: int = 0
    schema_version: int = SCHEMA_VERSION

    def to_json(self) -> dict:
        prov = {"tool_version": __version__, **self.provenance}
        return {
            "schema_version": self.schema_version,
            "name": self.name,
            "kind": self.kind,
            "camera": asdict(self.camera),
            "T_body_camera": np.asarray(self.T_body_camera).tolist(),
            "world_frame": self.world_frame,
            "provenance": prov,
            "count": int(self.count),
        }

    @staticmethod
    def from_json(d: dict, path: Path | str) -> "DatasetMeta":
        for key in ("schema_version", "name", "kind", "camera"):
            if key not in d:
                raise DatasetError(path, f"missing field '{key}'", column=key)
        if int(d["schema_version"]) > SCHEMA_VERSION:
            raise DatasetError(path, f"schema_version {d['schema_version']} is newer than this nvsaug "
                               f"understands ({SCHEMA_VERSION}); upgrade nvsaug", column="schema_version")
        if d["kind"] not in KINDS:
            raise DatasetError(path, f"kind must be one of {KINDS}, got {d['kind']!r}", column="kind")
        T = np.asarray(d.get("T_body_camera", DEFAULT_T_BODY_CAMERA), dtype=np.float64)
        if T.shape != (4, 4) or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6):
            raise DatasetError(path, "T_body_camera must be a 4x4 rigid transform", column="T_body_camera")
        return DatasetMeta(
            name=str(d["name"]), kind=d["kind"], camera=Camera.from_dict(d["camera"], path), T_body_camera=T,
            world_frame=str(d.get("world_frame", "ENU")), provenance=dict(d.get("provenance", {})),
            count=int(d.get("count", 0)), schema_version=int(d["schema_version"]),
        )


# --------------------------------------------------------------------------------------------
# Poses table
# --------------------------------------------------------------------------------------------


@dataclass
class Poses:
    """Camera-to-world poses in row order: names (N,), t_ns (N,) int64, positions (N,3), quats (N,4)."""

    images: list[str]
    t_ns: np.ndarray
    positions: np.ndarray
    quats: np.ndarray

    def __post_init__(self):
        self.t_ns = np.asarray(self.t_ns, dtype=np.int64).reshape(-1)
        self.positions = np.asarray(self.positions, dtype=np.float64).reshape(-1, 3)
        self.quats = quat_canonical(np.asarray(self.quats, dtype=np.float64).reshape(-1, 4)) if len(self.images) else np.zeros((0, 4))
        n = len(self.images)
        if not (len(self.t_ns) == len(self.positions) == len(self.quats) == n):
            raise ValueError("Poses: images, t_ns, positions and quats must have the same length")

    def __len__(self) -> int:
        return len(self.images)

    def subset(self, idx: Iterable[int] | np.ndarray) -> "Poses":
        idx = np.asarray(list(idx) if not isinstance(idx, np.ndarray) else idx)
        if idx.dtype == bool:
            idx = np.flatnonzero(idx)
        return Poses([self.images[i] for i in idx], self.t_ns[idx], self.positions[idx], self.quats[idx])

    def index(self) -> dict[str, int]:
        return {n: i for i, n in enumerate(self.images)}

    def matrices(self) -> np.ndarray:
        from nvsaug.geometry import pose_to_T

        return pose_to_T(self.positions, self.quats)

    @staticmethod
    def concat(parts: list["Poses"]) -> "Poses":
        return Poses(
            [n for p in parts for n in p.images],
            np.concatenate([p.t_ns for p in parts]) if parts else np.zeros(0, np.int64),
            np.concatenate([p.positions for p in parts]) if parts else np.zeros((0, 3)),
            np.concatenate([p.quats for p in parts]) if parts else np.zeros((0, 4)),
        )


def poses_to_csv(poses: Poses, extra: dict[str, list] | None = None) -> str:
    """Serialise poses (and optional extra columns, appended after the standard ones)."""
    extra = extra or {}
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(POSE_COLUMNS + list(extra))
    for i, name in enumerate(poses.images):
        p, q = poses.positions[i], poses.quats[i]
        w.writerow([name, int(poses.t_ns[i])] + [repr(float(v)) for v in p] + [repr(float(v)) for v in q]
                   + [extra[k][i] for k in extra])
    return buf.getvalue()


def write_poses_csv(path: Path | str, poses: Poses, extra: dict[str, list] | None = None) -> Path:
    return atomic_write_text(path, poses_to_csv(poses, extra))


def read_poses_csv(path: Path | str, require: tuple[str, ...] = tuple(POSE_COLUMNS),
                   keep_extra: bool = False) -> Poses | tuple[Poses, dict[str, list[str]]]:
    """Read and validate a poses table.

    ``require`` lists the columns that must be present; ``image`` and ``t_ns`` may be left out of it
    (then images are numbered ``000000.png``… in row order and ``t_ns`` is the row index).
    Errors name the file, the 1-based data row (header is row 0) and the column.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "file not found")
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        header = reader.fieldnames or []
        header = [h.strip() for h in header]
        reader.fieldnames = header
        missing = [c for c in require if c not in header]
        if missing:
            raise DatasetError(path, f"missing column(s) {missing}; header is {header}, expected "
                               f"{','.join(POSE_COLUMNS)}", row=0, column=missing[0])
        for c in ("x", "y", "z", "qw", "qx", "qy", "qz"):
            if c not in header:
                raise DatasetError(path, f"missing column '{c}'", row=0, column=c)
        names, ts, pos, quats = [], [], [], []
        extra_cols = [h for h in header if h not in POSE_COLUMNS]
        extra: dict[str, list[str]] = {c: [] for c in extra_cols}
        seen: set[str] = set()
        for r, row in enumerate(reader, start=1):
            name = (row.get("image") or "").strip() if "image" in header else f"{r - 1:06d}.png"
            if not name:
                raise DatasetError(path, "empty image name", row=r, column="image")
            check_name(name, path, r)
            if name in seen:
                raise DatasetError(path, f"duplicate image name {name!r}", row=r, column="image")
            seen.add(name)
            if "t_ns" in header:
                v = (row.get("t_ns") or "").strip()
                try:
                    t = int(v)
                except ValueError:
                    raise DatasetError(path, f"t_ns must be an integer number of nanoseconds, got {v!r}",
                                       row=r, column="t_ns") from None
            else:
                t = r - 1
            vals = []
            for c in ("x", "y", "z", "qw", "qx", "qy", "qz"):
                v = row.get(c)
                try:
                    fv = float(v)
                except (TypeError, ValueError):
                    raise DatasetError(path, f"expected a number, got {v!r}", row=r, column=c) from None
                if not np.isfinite(fv):
                    raise DatasetError(path, f"expected a finite number, got {v!r}", row=r, column=c)
                vals.append(fv)
            q = np.array(vals[3:])
            nq = np.linalg.norm(q)
            if abs(nq - 1.0) > QUAT_NORM_TOL:
                raise DatasetError(path, f"quaternion (qw,qx,qy,qz)={tuple(vals[3:])} has norm {nq:.6f}; "
                                   f"expected a unit quaternion (|q|=1 ± {QUAT_NORM_TOL})", row=r, column="qw")
            names.append(name)
            ts.append(t)
            pos.append(vals[:3])
            quats.append(q / nq)
            for c in extra_cols:
                extra[c].append(row.get(c, ""))
    poses = Poses(names, np.array(ts, np.int64), np.array(pos).reshape(-1, 3), np.array(quats).reshape(-1, 4))
    return (poses, extra) if keep_extra else poses


# --------------------------------------------------------------------------------------------
# Dataset
# --------------------------------------------------------------------------------------------


@dataclass
class Dataset:
    root: Path
    meta: DatasetMeta
    poses: Poses

    @property
    def image_dir(self) -> Path:
        return self.root / "images"

    def image_path(self, name: str) -> Path:
        """``images/name``; a name that would leave ``images/`` raises :class:`DatasetError`."""
        check_name(name, self.root / "poses.csv", root=self.image_dir)
        return self.image_dir / name

    def split(self, which: str) -> list[str]:
        return read_split(self.root, which)

    def load_image(self, name: str) -> np.ndarray:
        """RGB uint8 (H, W, 3); the decoded-size limit is checked first (:func:`nvsaug.files.decode_image`)."""
        import cv2

        from nvsaug.files import decode_image

        return cv2.cvtColor(decode_image(self.image_path(name)), cv2.COLOR_BGR2RGB)

    def sensors_path(self) -> Path:
        return self.root / "sensors.csv"


#: the files and folders of a dataset: what a stage that reads one fingerprints (absent ones count as absent)
DATASET_FILES = ("dataset.json", "poses.csv", "sensors.csv", "splits", "images", "images_mask.png")


def dataset_files(root: Path | str) -> list[Path]:
    """``root / name`` for every name of :data:`DATASET_FILES`."""
    return [Path(root) / n for n in DATASET_FILES]


def read_dataset(root: Path | str, check_images: bool = True) -> Dataset:
    """Read and validate ``dataset.json`` + ``poses.csv`` (+ that every listed image exists)."""
    root = Path(root)
    mpath = root / "dataset.json"
    if not mpath.is_file():
        raise DatasetError(mpath, "not found: is this a dataset folder (dataset.json, images/, poses.csv)?")
    try:
        d = json.loads(mpath.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(mpath, f"invalid JSON at line {e.lineno} column {e.colno}: {e.msg}") from None
    meta = DatasetMeta.from_json(d, mpath)
    poses = read_poses_csv(root / "poses.csv")
    if meta.count and meta.count != len(poses):
        raise DatasetError(mpath, f"count is {meta.count} but poses.csv has {len(poses)} rows; "
                           "rewrite dataset.json or poses.csv", column="count")
    for r, name in enumerate(poses.images, start=1):
        check_name(name, root / "poses.csv", r, root=root / "images")
    if check_images:
        for r, name in enumerate(poses.images, start=1):
            if not (root / "images" / name).is_file():
                raise DatasetError(root / "poses.csv", f"image {name!r} not found in {root / 'images'}",
                                   row=r, column="image")
    for which in SPLITS:
        sp = root / "splits" / f"{which}.txt"
        if sp.is_file():
            known = set(poses.images)
            for r, name in enumerate(_read_lines(sp), start=1):
                check_name(name, sp, r)
                if name not in known:
                    raise DatasetError(sp, f"image {name!r} is not in poses.csv", row=r, column="image")
    return Dataset(root, meta, poses)


def write_dataset_files(root: Path | str, meta: DatasetMeta, poses: Poses,
                        extra_columns: dict[str, list] | None = None) -> Path:
    """Write ``poses.csv`` then ``dataset.json`` (each atomically); images must already be in ``images/``."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    meta.count = len(poses)
    write_poses_csv(root / "poses.csv", poses, extra_columns)
    atomic_write_json(root / "dataset.json", meta.to_json())
    return root


def encode_image(name: Path | str, rgb: np.ndarray, jpeg_quality: int = 95) -> bytes:
    """Encode an RGB uint8 image by the extension of ``name`` (.png / .jpg; none → .png)."""
    import cv2

    ext = Path(name).suffix.lower() or ".png"
    params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if ext in (".jpg", ".jpeg") else []
    ok, buf = cv2.imencode(ext, cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise ValueError(f"{name}: could not encode an image with extension {ext!r}")
    return buf.tobytes()


def write_image(path: Path | str, rgb: np.ndarray, jpeg_quality: int = 95) -> Path:
    """Encode an RGB uint8 image by extension (.png / .jpg) and write it atomically."""
    return atomic_write_bytes(path, encode_image(path, rgb, jpeg_quality))


def _read_lines(path: Path) -> list[str]:
    return [ln.strip() for ln in path.read_text().splitlines() if ln.strip()]


def read_split(root: Path | str, which: str) -> list[str]:
    if which not in SPLITS:
        raise ConfigError(f"split must be one of {SPLITS}, got {which!r}")
    p = Path(root) / "splits" / f"{which}.txt"
    if not p.is_file():
        raise DatasetError(p, f"split '{which}' not found; create it with `nvsaug split`")
    return [check_name(n, p, r) for r, n in enumerate(_read_lines(p), start=1)]


def write_splits(root: Path | str, splits: dict[str, list[str]]) -> None:
    for which, names in splits.items():
        if which not in SPLITS:
            raise ConfigError(f"split must be one of {SPLITS}, got {which!r}")
        atomic_write_text(Path(root) / "splits" / f"{which}.txt", "".join(n + "\n" for n in names))


def random_splits(names: list[str], fractions=(0.6, 0.2, 0.2), seed: int = 0) -> dict[str, list[str]]:
    """Random train/val/test split (the paper's interpolation test uses 60/20/20)."""
    if abs(sum(fractions) - 1.0) > 1e-6:
        raise ConfigError(f"split fractions must sum to 1, got {fractions}")
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(names))
    n_tr = int(round(fractions[0] * len(names)))
    n_va = int(round(fractions[1] * len(names)))
    pick = lambda idx: [names[i] for i in sorted(idx)]  # noqa: E731
    return {"train": pick(order[:n_tr]), "val": pick(order[n_tr:n_tr + n_va]), "test": pick(order[n_tr + n_va:])}


# --------------------------------------------------------------------------------------------
# sensors.csv: raw sensor readings at frame times (written by ingest, read by e.g. an EKF)
# --------------------------------------------------------------------------------------------

#: Leading columns of sensors.csv; writers may append more (``*_ns`` integer, ``flags`` text, others float).
SENSOR_COLUMNS = ["image", "t_ns", "usbl_x", "usbl_y", "altimeter_range",
                  "compass_qw", "compass_qx", "compass_qy", "compass_qz"]
_TEXT_COLUMNS = ("image", "flags")


def write_sensors_csv(path: Path | str, columns: dict[str, list]) -> Path:
    """Write a sensors table (columns in the given order; ``image``/``flags`` text, ``*_ns`` int, else float)."""
    names = list(columns)
    n = len(next(iter(columns.values()))) if columns else 0
    if any(len(v) != n for v in columns.values()):
        raise ValueError("write_sensors_csv: all columns must have the same length")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for i in range(n):
        w.writerow([str(columns[c][i]) if c in _TEXT_COLUMNS else int(columns[c][i]) if c.endswith("_ns")
                    else repr(float(columns[c][i])) for c in names])
    return atomic_write_text(path, buf.getvalue())


def read_sensors_csv(path: Path | str) -> dict[str, list[str] | np.ndarray]:
    """Read a sensors table: ``image``/``flags`` as lists of str, ``*_ns`` int64 arrays, other columns float64."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "file not found")
    with open(path, newline="") as f:
        rd = csv.DictReader(f)
        header = [h.strip() for h in (rd.fieldnames or [])]
        rd.fieldnames = header
        for c in ("image", "t_ns"):
            if c not in header:
                raise DatasetError(path, f"missing column '{c}'; header is {header}", row=0, column=c)
        cols: dict[str, list] = {c: [] for c in header}
        for r, row in enumerate(rd, start=1):
            for c in header:
                v = (row.get(c) or "").strip()
                if c in _TEXT_COLUMNS:
                    cols[c].append(v)
                    continue
                try:
                    cols[c].append(int(v) if c.endswith("_ns") else (float(v) if v else float("nan")))
                except ValueError:
                    raise DatasetError(path, f"expected {'an integer' if c.endswith('_ns') else 'a number'}, "
                                       f"got {v!r}", row=r, column=c) from None
    return {c: (v if c in _TEXT_COLUMNS else np.asarray(v, dtype=np.int64 if c.endswith("_ns") else np.float64))
            for c, v in cols.items()}
