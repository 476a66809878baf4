"""Headless rendering of a :class:`~nvsaug.synth.scene.Scene` with pyrender (OSMesa by default).

``Renderer.render(T_wc)`` takes a camera-to-world pose in OpenCV axes and returns the lit colour J
(float RGB in [0, 1], before the water) and the range z (m, +inf where nothing is hit). Lighting: an
ROV lamp (spot light at the camera, along the optical axis) plus dim daylight from above whose
intensity falls as ``exp(-Kd · depth)``. pyrender's pixel centres are at +0.5, so the OpenCV principal
point (cx, cy) is passed as (cx + 0.5, cy + 0.5).
"""

from __future__ import annotations

import numpy as np

from nvsaug.dataset import Camera
from nvsaug.geometry import opencv_to_opengl
from nvsaug.gl import load_pyrender
from nvsaug.synth.scene import Scene
from nvsaug.synth.water import range_from_depth, ray_norms

LAMP_INTENSITY = {"basin": 9.0, "pillar": 2.0}


def default_camera(width: int, height: int, hfov_deg: float = 70.0) -> Camera:
    """Pinhole camera with square pixels and the principal point at the image centre (OpenCV pixels)."""
    fx = 0.5 * width / np.tan(np.radians(hfov_deg) / 2)
    return Camera(width, height, float(fx), float(fx), (width - 1) / 2.0, (height - 1) / 2.0)


#: a fresh OSMesa context every this many frames. The lit render of one context keeps ≈ 15.6 MB per frame at 320×240
#: (the basin scene; 1.9 MB depth-only), so a 108 s run (1,080 frames) grew synth to 19 GB; deleting the context
#: frees it. Recycling every 25 frames: 2.9 MB per frame over 150 frames (the last chunk's), 45 s for them.
RECYCLE_EVERY = 25


class Renderer:
    def __init__(self, scene: Scene, camera: Camera, water_Kd: float = 0.12, lamp_intensity: float | None = None):
        pyrender = load_pyrender()

        self.scene, self.camera = scene, camera
        self.pr = pyrender
        self.s = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[0.0, 0.0, 0.0])
        for p in scene.parts:
            tex = pyrender.Texture(source=p.texture, source_channels="RGB",
                                   sampler=pyrender.Sampler(magFilter=9729, minFilter=9987))  # LINEAR, LINEAR_MIPMAP_LINEAR
            mat = pyrender.MetallicRoughnessMaterial(baseColorTexture=tex, metallicFactor=p.metallic,
                                                     roughnessFactor=p.roughness, doubleSided=True)
            prim = pyrender.Primitive(positions=p.vertices.astype(np.float32), indices=p.faces.astype(np.uint32),
                                      texcoord_0=p.uv.astype(np.float32), normals=_vertex_normals(p.vertices, p.faces),
                                      material=mat)
            self.s.add(pyrender.Mesh([prim], name=p.name))
        c = camera
        self.cam_node = self.s.add(pyrender.IntrinsicsCamera(c.fx, c.fy, c.cx + 0.5, c.cy + 0.5, znear=0.05, zfar=60.0))
        lamp = LAMP_INTENSITY.get(scene.name, 6.0) if lamp_intensity is None else lamp_intensity
        self.lamp_node = self.s.add(pyrender.SpotLight(color=np.array([1.0, 0.97, 0.9]), intensity=lamp,
                                                       innerConeAngle=np.radians(20), outerConeAngle=np.radians(50)))
        self.water_Kd = water_Kd
        self.sun = pyrender.DirectionalLight(color=np.array([0.8, 0.95, 1.0]), intensity=1.0)
        T_sun = np.eye(4)
        T_sun[:3, :3] = np.array([[1.0, 0, 0], [0, 0.9397, -0.3420], [0, 0.3420, 0.9397]])  # 20° off vertical, -z down
        self.sun_node = self.s.add(self.sun, pose=T_sun)
        self.r = pyrender.OffscreenRenderer(c.width, c.height)
        self.frames = 0
        self.norms = ray_norms(c.width, c.height, c.fx, c.fy, c.cx, c.cy)

    def render(self, T_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(J float32 (H,W,3) in [0,1], range float32 (H,W), +inf for no hit) seen from camera-to-world ``T_wc``."""
        T_gl = opencv_to_opengl(T_wc)
        self.s.set_pose(self.cam_node, T_gl)
        self.s.set_pose(self.lamp_node, T_gl)
        depth_below = max(0.0, -float(T_wc[2, 3]))
        self.sun.intensity = 2.5 * float(np.exp(-self.water_Kd * depth_below))
        if self.frames and self.frames % RECYCLE_EVERY == 0:  # bounded memory (RECYCLE_EVERY)
            self.r.delete()
            self.r = self.pr.OffscreenRenderer(self.camera.width, self.camera.height)
        self.frames += 1
        color, depth = self.r.render(self.s)
        J = color.astype(np.float32) / 255.0
        return J, range_from_depth(depth, self.norms)

    def close(self) -> None:
        if self.r is not None:
            self.r.delete()
            self.r = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return n.astype(np.float32)
