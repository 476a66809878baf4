"""What posegen measures distances against: a triangle mesh, the recon's sparse points, or a field's depth.

Every backend answers the same three questions, in world coordinates (ENU, metres):

- ``cast(origins, dirs)``: distance ``t`` along unit rays to the first structure hit (``inf`` on a miss);
- ``nearest(points)``: Euclidean distance from each point to the structure;
- ``points_lo/points_hi``: the structure's axis-aligned box (robust percentiles for point clouds).

Sparse points are turned into a surface by voxelisation: every occupied voxel of edge ``voxel`` becomes a
closed cube of 12 triangles, so point clouds and meshes share one ray caster (open3d ``RaycastingScene``).
A field becomes a point cloud by back-projecting its expected depth at the source poses
(``X = c + R_wc · d·K⁻¹[u, v, 1]ᵀ`` for pixels with accumulation ≥ ``min_accumulation``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nvsaug.errors import NvsaugError
from nvsaug.dataset import Camera, DatasetError  # noqa: F401  (re-exported)
from nvsaug.files import file_digest


class Structure:
    """Ray casting and nearest-distance queries against a triangle mesh (open3d ``RaycastingScene``)."""

    kind = "mesh"

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                 source: str = "", digest: str = "", seabed_z: float | None = None, oriented: bool = False):
        import open3d as o3d

        #: outward-facing normals are trusted (closed, consistently wound): a ray whose first hit is a
        #: back face starts inside the structure
        self.oriented = oriented

        self._o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(vertices, np.float32)),
                                 o3d.core.Tensor(np.ascontiguousarray(faces, np.uint32)))
        self.points_lo, self.points_hi = np.asarray(lo, float), np.asarray(hi, float)
        self.source, self.digest = source, digest
        #: estimated seabed height (lowest structure surface), used when no ``seabed_z`` is given
        self.seabed_z = float(lo[2]) if seabed_z is None else float(seabed_z)

    # -- queries ---------------------------------------------------------------------------------
    def cast(self, origins: np.ndarray, dirs: np.ndarray, with_backface: bool = False):
        """Distance along unit rays to the first hit, ``inf`` where a ray hits nothing.

        With ``with_backface`` also a mask of hits on a back face (``n·d > 0``; all False unless oriented).
        """
        origins = np.asarray(origins, np.float32).reshape(-1, 3)
        dirs = np.asarray(dirs, np.float32).reshape(-1, 3)
        if len(origins) == 0:
            return (np.zeros(0), np.zeros(0, bool)) if with_backface else np.zeros(0)
        rays = self._o3d.core.Tensor(np.concatenate([origins, dirs], axis=1))
        r = self.scene.cast_rays(rays)
        t = r["t_hit"].numpy().astype(np.float64)
        if not with_backface:
            return t
        if not self.oriented:
            return t, np.zeros(len(t), bool)
        back = np.isfinite(t) & (np.einsum("ij,ij->i", r["primitive_normals"].numpy(), dirs) > 0)
        return t, back

    def nearest(self, points: np.ndarray) -> np.ndarray:
        points = np.asarray(points, np.float32).reshape(-1, 3)
        if len(points) == 0:
            return np.zeros(0)
        return self.scene.compute_distance(self._o3d.core.Tensor(points)).numpy().astype(np.float64)

    def describe(self) -> dict:
        return {"kind": self.kind, "source": self.source, "digest": self.digest,
                "bounds_lo": self.points_lo.tolist(), "bounds_hi": self.points_hi.tolist(),
                "seabed_z": self.seabed_z}

    # -- constructors ----------------------------------------------------------------------------
    @staticmethod
    def from_mesh_file(path: Path | str) -> "Structure":
        """A mesh file (``.ply``, ``.glb``, ``.obj``…; a glTF scene is flattened with its node transforms)."""
        import trimesh

        path = Path(path)
        if not path.is_file():
            raise DatasetError(path, "mesh file not found (pass --mesh a .ply/.glb/.obj of the structure)")
        try:
            mesh = trimesh.load(path, force="mesh")
        except Exception as e:  # trimesh raises many types
            raise DatasetError(path, f"cannot read mesh ({e}); expected a triangle mesh file") from None
        if not hasattr(mesh, "faces") or len(mesh.faces) == 0:
            raise DatasetError(path, "mesh has no triangles; pass a triangle mesh, or the points with --points")
        return Structure.from_trimesh(mesh, source=str(path), digest=file_digest(path))

    @staticmethod
    def from_trimesh(mesh, source: str = "trimesh", digest: str = "") -> "Structure":
        v = np.asarray(mesh.vertices, float)
        oriented = bool(mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0)
        return Structure(v, np.asarray(mesh.faces), v.min(0), v.max(0), source=source, digest=digest,
                         oriented=oriented)


class PointStructure(Structure):
    """Sparse points as a surface: occupied voxels become cubes; nearest distance is to the points."""

    kind = "points"

    def __init__(self, points: np.ndarray, voxel: float | None = None, source: str = "", digest: str = "",
                 outlier_factor: float = 5.0):
        from scipy.spatial import cKDTree

        pts = np.asarray(points, float).reshape(-1, 3)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts) < 8:
            raise NvsaugError(f"{source or 'points'}: need at least 8 finite structure points, got {len(pts)}")
        tree = cKDTree(pts)
        k = min(5, len(pts))
        dk = tree.query(pts, k=k)[0][:, -1]  # distance to the 4th neighbour
        med = float(np.median(dk))
        keep = dk <= outlier_factor * max(med, 1e-9)  # isolated points are triangulation noise
        pts = pts[keep]
        self.points = pts
        self.tree = cKDTree(pts)
        self.voxel = float(voxel) if voxel else float(np.clip(2.0 * med, 0.01, 0.5))
        vox = np.unique(np.floor(pts / self.voxel).astype(np.int64), axis=0)
        verts, faces = _voxel_cubes(vox, self.voxel)
        lo, hi = np.percentile(pts, 0.5, axis=0), np.percentile(pts, 99.5, axis=0)
        super().__init__(verts, faces, lo, hi, source=source, digest=digest,
                         seabed_z=float(np.percentile(pts[:, 2], 1.0)), oriented=True)

    def nearest(self, points: np.ndarray) -> np.ndarray:
        points = np.asarray(points, float).reshape(-1, 3)
        if len(points) == 0:
            return np.zeros(0)
        return self.tree.query(points, k=1)[0]

    def describe(self) -> dict:
        return {**super().describe(), "voxel": self.voxel, "n_points": int(len(self.points))}

    @staticmethod
    def from_ply(path: Path | str, voxel: float | None = None) -> "PointStructure":
        """The recon's ``points3D.ply`` (world frame)."""
        from nvsaug.ply import read_ply

        path = Path(path)
        if not path.is_file():
            raise DatasetError(path, "points file not found (the recon writes RECON/points3D.ply)")
        pts = read_ply(path)[0]
        if len(pts) == 0:
            raise DatasetError(path, "no points read; expected a PLY point cloud with x, y, z vertices")
        return PointStructure(pts, voxel, source=str(path), digest=file_digest(path))


def _voxel_cubes(vox: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray]:
    """Closed cubes (8 vertices, 12 triangles each) for integer voxel indices ``vox`` (N, 3)."""
    corners = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                        [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
    tris = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                     [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]])
    verts = ((vox[:, None, :] + corners[None]) * size).reshape(-1, 3)
    faces = (tris[None] + 8 * np.arange(len(vox))[:, None, None]).reshape(-1, 3)
    return verts, faces


def pixel_rays(camera: Camera, nx: int, ny: int) -> np.ndarray:
    """Unit viewing directions in the camera frame (OpenCV) through an ``nx × ny`` grid of pixel centres.

    ``d ∝ K⁻¹[u, v, 1]ᵀ`` (distortion inverted: :func:`nvsaug.render.scene.camera_dirs`, the one
    camera-to-ray function) for ``u = (i + ½)·W/nx − ½``.
    """
    from nvsaug.render.scene import camera_dirs

    u = (np.arange(nx) + 0.5) * camera.width / nx - 0.5
    v = (np.arange(ny) + 0.5) * camera.height / ny - 0.5
    uu, vv = np.meshgrid(u, v)
    d = camera_dirs(camera, uu, vv).reshape(-1, 3)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def points_from_field(renderer, T_wcs: np.ndarray, width: int = 32, height: int = 24,
                      min_accumulation: float = 0.5, max_poses: int = 200) -> np.ndarray:
    """World points of a field's surface: expected depth back-projected at (up to ``max_poses``) source poses."""
    cam = renderer.camera.scaled(width, height)
    T_wcs = np.asarray(T_wcs, float).reshape(-1, 4, 4)
    pick = np.unique(np.linspace(0, len(T_wcs) - 1, min(max_poses, len(T_wcs))).round().astype(int))
    from nvsaug.render.scene import camera_dirs_grid

    rays = camera_dirs_grid(cam)  # z = 1, the rays the field renders
    out = []
    for i in pick:
        r = renderer.render(T_wcs[i], cam)
        ok = (np.asarray(r.accumulation) >= min_accumulation) & np.isfinite(r.depth) & (np.asarray(r.depth) > 0)
        Xc = rays[ok] * np.asarray(r.depth)[ok][:, None]
        out.append(Xc @ T_wcs[i, :3, :3].T + T_wcs[i, :3, 3])
    return np.concatenate(out) if out else np.zeros((0, 3))
