"""The two built-in structures as UV-textured triangle meshes in the world frame (ENU, metres).

basin
    six piles of three stacked yellow oil drums (r 0.3 m, h 0.95 m) on 0.15 m plinths, in a 2 × 3 grid,
    joined by steel pipes; footprint 3.9 m (x) × 4.6 m (y), 3.0 m tall, centred on x = y = 0,
    on a tiled basin floor at ``seabed_z = -5``.
pillar
    a 5 m tall, 0.5 m diameter concrete pillar at x = y = 0, fouled with barnacles (texture and radial
    bumps) and algae, standing on a sandy seabed at ``seabed_z = -6``.

The scene depends only on its name (fixed texture seed), so every run of a scene sees the same structure.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from nvsaug.errors import ConfigError
from nvsaug.synth import textures as tx

SCENES = ("basin", "pillar")


@dataclass
class Part:
    """One textured mesh: vertices (N,3) world, faces (M,3), uv (N,2) in [0,1] (v up), texture RGB uint8."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    texture: np.ndarray
    roughness: float = 0.8
    metallic: float = 0.0
    structure: bool = True  # False for the floor / seabed


@dataclass
class Scene:
    name: str
    parts: list[Part]
    seabed_z: float
    bounds_min: np.ndarray  # structure bounds (floor excluded), world frame
    bounds_max: np.ndarray
    standoff: float  # nominal camera-to-structure distance (m), the d of the d-loss
    info: dict = field(default_factory=dict)

    @property
    def centre(self) -> np.ndarray:
        return 0.5 * (self.bounds_min + self.bounds_max)

    def structure_parts(self) -> list[Part]:
        return [p for p in self.parts if p.structure]


# --------------------------------------------------------------------------------------------
# UV primitives
# --------------------------------------------------------------------------------------------


def _grid_faces(rows: int, cols: int) -> np.ndarray:
    """Faces of a (rows+1) × (cols+1) vertex grid, counter-clockwise seen from outside (+normal)."""
    i, j = np.mgrid[0:rows, 0:cols]
    a = (i * (cols + 1) + j).ravel()
    b, c, d = a + 1, a + cols + 1, a + cols + 2
    return np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.int64)


def cylinder_uv(radius: float, height: float, sections: int = 48, rings: int = 1,
                radial_offset: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Open cylinder along +z from z=0 to z=height; u around (seam duplicated), v = z / height.

    ``radial_offset`` (rings+1, sections+1) displaces vertices along the normal (bumps).
    """
    th = np.linspace(0.0, 2 * np.pi, sections + 1)
    zz = np.linspace(0.0, height, rings + 1)
    T, Z = np.meshgrid(th, zz)  # (rings+1, sections+1)
    R = radius + (radial_offset if radial_offset is not None else 0.0)
    if radial_offset is not None:
        R[:, -1] = R[:, 0]
    v = np.stack([R * np.cos(T), R * np.sin(T), Z], -1).reshape(-1, 3)
    uv = np.stack([T / (2 * np.pi), Z / height], -1).reshape(-1, 2)
    return v, _grid_faces(rings, sections), uv


def disc_uv(radius: float, z: float, sections: int = 48, up: bool = True):
    """Flat cap at height z facing +z (up) or -z; planar UV."""
    th = np.linspace(0.0, 2 * np.pi, sections, endpoint=False)
    v = np.concatenate([[[0.0, 0.0, z]], np.stack([radius * np.cos(th), radius * np.sin(th), np.full_like(th, z)], 1)])
    uv = 0.5 + 0.5 * v[:, :2] / radius
    k = np.arange(sections)
    f = np.stack([np.zeros(sections, int), 1 + k, 1 + (k + 1) % sections], 1)
    if not up:
        f = f[:, [0, 2, 1]]
    return v, f.astype(np.int64), uv


def plane_uv(x0: float, x1: float, y0: float, y1: float, z: float, repeat: float = 1.0):
    """Horizontal rectangle facing +z; UV repeats ``repeat`` times across it."""
    v = np.array([[x0, y0, z], [x1, y0, z], [x0, y1, z], [x1, y1, z]], float)
    uv = np.array([[0, 0], [repeat, 0], [0, repeat], [repeat, repeat]], float)
    return v, np.array([[0, 1, 3], [0, 3, 2]], np.int64), uv


def atlas_merge(parts: list[Part], name: str, cols: int) -> Part:
    """Merge parts with equal-size textures into one mesh with a texture atlas (one draw call).

    Each part's UVs must lie in [0, 1]; tile k sits at atlas row k // cols (from the top), column k % cols.
    """
    h, w = parts[0].texture.shape[:2]
    rows = (len(parts) + cols - 1) // cols
    atlas = np.zeros((rows * h, cols * w, 3), np.uint8)
    pieces = []
    for k, p in enumerate(parts):
        if p.texture.shape[:2] != (h, w):
            raise ValueError("atlas_merge needs equal texture sizes")
        r, c = divmod(k, cols)
        atlas[r * h:(r + 1) * h, c * w:(c + 1) * w] = p.texture
        uv = np.stack([(c + p.uv[:, 0]) / cols, 1.0 - (r + 1.0) / rows + p.uv[:, 1] / rows], 1)
        pieces.append((p.vertices, p.faces, uv))
    v, f, uv = _merge(pieces)
    return Part(name, v, f, uv, atlas, parts[0].roughness, parts[0].metallic, parts[0].structure)


def texture_merge(parts: list[Part], name: str) -> Part:
    """Merge parts that share one texture into one mesh."""
    v, f, uv = _merge([(p.vertices, p.faces, p.uv) for p in parts])
    return Part(name, v, f, uv, parts[0].texture, parts[0].roughness, parts[0].metallic, parts[0].structure)


def _rot_to(axis: np.ndarray) -> np.ndarray:
    """Rotation taking +z to unit ``axis``."""
    z = np.array([0.0, 0.0, 1.0])
    a = axis / np.linalg.norm(axis)
    c = float(np.dot(z, a))
    if c > 1 - 1e-12:
        return np.eye(3)
    if c < -1 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])
    k = np.cross(z, a)
    s = np.linalg.norm(k)
    k = k / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


def _merge(pieces):
    vs, fs, uvs, off = [], [], [], 0
    for v, f, uv in pieces:
        vs.append(v)
        fs.append(f + off)
        uvs.append(uv)
        off += len(v)
    return np.concatenate(vs), np.concatenate(fs), np.concatenate(uvs)


# --------------------------------------------------------------------------------------------
# Scenes
# --------------------------------------------------------------------------------------------

BARREL_R, BARREL_H, PLINTH_H, GAP = 0.30, 0.95, 0.15, 0.0


def basin_scene() -> Scene:
    rng = np.random.default_rng(20240601)
    seabed_z = -5.0
    plinths: list[Part] = []
    barrels: list[Part] = []
    lids: list[Part] = []
    pipes: list[Part] = []
    plinth_tex = tx.pipe_texture(rng, 256, 64)
    lid_tex = tx.lid_texture(rng)
    xs = (-1.65, 1.65)
    ys = (-2.0, 0.0, 2.0)
    k = 0
    for ix, x in enumerate(xs):
        for iy, y in enumerate(ys):
            # plinth (a short wide cylinder = concrete block)
            v, f, uv = _merge([cylinder_uv(BARREL_R + 0.04, PLINTH_H, 32), disc_uv(BARREL_R + 0.04, PLINTH_H, 32)])
            plinths.append(Part(f"plinth{ix}{iy}", v + [x, y, seabed_z], f, uv, plinth_tex, 0.9))
            for level in range(3):
                k += 1
                z0 = seabed_z + PLINTH_H + level * (BARREL_H + GAP)
                yaw = rng.uniform(0, 2 * np.pi)
                v, f, uv = cylinder_uv(BARREL_R, BARREL_H, 64, 1)
                c, s = np.cos(yaw), np.sin(yaw)
                v = v @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T
                barrels.append(Part(f"barrel{k:02d}", v + [x, y, z0], f, uv,
                                  tx.barrel_texture(rng, f"N{k:02d}"), 0.6))
                lv, lf, luv = _merge([disc_uv(BARREL_R, BARREL_H, 48, True), disc_uv(BARREL_R, 0.0, 48, False)])
                lids.append(Part(f"lid{k:02d}", lv + [x, y, z0], lf, luv, lid_tex, 0.6))
    # pipes: horizontal runs joining neighbouring piles at two heights, plus a top rail per column
    pipe_tex = tx.pipe_texture(rng)
    runs = []
    for x in xs:
        for zrel in (1.0, 2.05):
            runs.append(((x, ys[0], zrel), (x, ys[-1], zrel)))
    for y in ys:
        runs.append(((xs[0], y, 1.55), (xs[1], y, 1.55)))
    runs.append(((xs[0], ys[0], 0.6), (xs[1], ys[-1], 2.6)))  # a diagonal brace
    for n, (a, b) in enumerate(runs):
        a = np.array(a) + [0, 0, seabed_z]
        b = np.array(b) + [0, 0, seabed_z]
        d = b - a
        L = float(np.linalg.norm(d))
        v, f, uv = cylinder_uv(0.05, L, 16, 1)
        uv = uv * [1.0, max(1.0, L / 0.5)]  # repeat the pipe texture every 0.5 m
        v = v @ _rot_to(d).T + a
        pipes.append(Part(f"pipe{n}", v, f, uv, pipe_tex, 0.4, 0.3))
    parts = [atlas_merge(barrels, "barrels", 3), texture_merge(lids, "lids"), texture_merge(plinths, "plinths"),
             texture_merge(pipes, "pipes")]
    allv = np.concatenate([p.vertices for p in parts])
    bmin, bmax = allv.min(0), allv.max(0)
    fv, ff, fuv = plane_uv(-21.0, 21.0, -21.0, 21.0, seabed_z, repeat=6.0)  # 0.25 m tiles
    parts.append(Part("floor", fv, ff, fuv, tx.floor_texture(rng), 0.95, structure=False))
    return Scene("basin", parts, seabed_z, bmin, bmax, standoff=2.5,
                 info={"piles": 6, "barrels_per_pile": 3, "barrel_radius": BARREL_R, "barrel_height": BARREL_H})


def pillar_scene() -> Scene:
    rng = np.random.default_rng(20240602)
    seabed_z = -6.0
    height, radius = 5.0, 0.25
    tex, bump = tx.pillar_texture(rng)
    sections, rings = 96, 160
    # radial bumps sampled from the barnacle relief map (row 0 = top)
    rr = np.clip(((1 - np.linspace(0, 1, rings + 1)) * (bump.shape[0] - 1)).round().astype(int), 0, bump.shape[0] - 1)
    cc = np.clip((np.linspace(0, 1, sections + 1) * (bump.shape[1] - 1)).round().astype(int), 0, bump.shape[1] - 1)
    offs = 0.02 * bump[rr][:, cc] + 0.006 * (tx.fbm((rings + 1, sections + 1), rng, 8, 3) - 0.5)
    v, f, uv = _merge([cylinder_uv(radius, height, sections, rings, offs), disc_uv(radius, height, 48)])
    parts = [Part("pillar", v + [0, 0, seabed_z], f, uv, tex, 0.9)]
    bmin = parts[0].vertices.min(0)
    bmax = parts[0].vertices.max(0)
    fv, ff, fuv = plane_uv(-24.0, 24.0, -24.0, 24.0, seabed_z, repeat=12.0)
    parts.append(Part("seabed", fv, ff, fuv, tx.seabed_texture(rng), 0.95, structure=False))
    return Scene("pillar", parts, seabed_z, bmin, bmax, standoff=1.0,
                 info={"height": height, "radius": radius})


@functools.lru_cache(maxsize=2)
def build_scene(name: str) -> Scene:
    """The named scene (cached per process: treat the result as read-only)."""
    if name == "basin":
        return basin_scene()
    if name == "pillar":
        return pillar_scene()
    raise ConfigError(f"unknown scene {name!r}; choose one of {SCENES}")


def scene_trimesh(scene: Scene, structure_only: bool = False):
    """One ``trimesh.Trimesh`` in the world frame with per-vertex colours sampled from the textures."""
    import trimesh

    meshes = []
    for p in scene.parts:
        if structure_only and not p.structure:
            continue
        tex = p.texture
        h, w = tex.shape[:2]
        u = np.mod(p.uv[:, 0], 1.0)
        vv = np.mod(p.uv[:, 1], 1.0)
        col = tex[np.clip(((1 - vv) * (h - 1)).round().astype(int), 0, h - 1),
                  np.clip((u * (w - 1)).round().astype(int), 0, w - 1)]
        rgba = np.concatenate([col, np.full((len(col), 1), 255, np.uint8)], 1)
        meshes.append(trimesh.Trimesh(p.vertices, p.faces, vertex_colors=rgba, process=False))
    return trimesh.util.concatenate(meshes)
