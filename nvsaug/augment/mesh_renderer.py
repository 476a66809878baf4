"""A second rendering backend: a coloured triangle mesh (e.g. the synth scene) drawn with pyrender.

It follows the field's renderer protocol (``.camera``, ``.digest``, ``.render(T_wc, camera, appearance)``
returning rgb / depth / accumulation / depth_std), so `render-views --mesh` writes ground-truth renders
of a synthetic scene in the same layout as field renders. Depth is pyrender's z-buffer depth (metres along
the camera z); accumulation is 1 where a triangle was hit, else 0; depth_std is 0.

OpenCV → OpenGL: ``T_wc_gl = T_wc · diag(1, −1, −1, 1)``; pixel centres differ by ½ pixel
(OpenCV pixel ``u`` is at GL window coordinate ``u + ½``), so pyrender gets ``cx + ½, cy + ½``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nvsaug.dataset import Camera
from nvsaug.files import file_digest
from nvsaug.geometry import opencv_to_opengl
from nvsaug.gl import load_pyrender
from nvsaug.render.api import RenderOutput


class MeshRenderer:
    def __init__(self, mesh_path: Path | str, camera: Camera, znear: float = 0.05, zfar: float = 200.0):
        import trimesh

        pyrender = load_pyrender()

        self._pyrender = pyrender
        self.path = Path(mesh_path)
        self.camera = camera
        self.digest = file_digest(self.path)
        mesh = trimesh.load(self.path, force="mesh")
        self.scene = pyrender.Scene(bg_color=[0, 0, 0, 0], ambient_light=[1.0, 1.0, 1.0])
        self.scene.add(pyrender.Mesh.from_trimesh(mesh, smooth=False))
        self.znear, self.zfar = znear, zfar
        self._renderer = None
        self._cam_node = None

    def render(self, T_wc: np.ndarray, camera: Camera, appearance: int | None = None) -> RenderOutput:
        pr = self._pyrender
        if self._renderer is None:
            self._renderer = pr.OffscreenRenderer(camera.width, camera.height)
        self._renderer.viewport_width, self._renderer.viewport_height = camera.width, camera.height
        cam = pr.IntrinsicsCamera(camera.fx, camera.fy, camera.cx + 0.5, camera.cy + 0.5, self.znear, self.zfar)
        if self._cam_node is not None:
            self.scene.remove_node(self._cam_node)
        self._cam_node = self.scene.add(cam, pose=opencv_to_opengl(T_wc))
        color, depth = self._renderer.render(self.scene, flags=pr.RenderFlags.FLAT)
        acc = (depth > 0).astype(np.float32)
        return RenderOutput(color.astype(np.float32) / 255.0, depth.astype(np.float32), acc,
                            np.zeros_like(acc))

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.delete()
            self._renderer = None
