"""Lawnmower inspection path: the true body pose as a smooth function of time.

The vehicle sweeps lanes back and forth in front of the structure (basin: along the west face, looking
east; pillar: arcs of ±100° around the pillar, looking at its axis), ``u(s) = -L/2·cos(π s)`` along a
lane (slowing at the ends), stepping its depth by the lane offsets ``dz ∈ {0, +a, 0, −a}`` at each lane
end so the mean depth is the requested one. Heading faces the structure; pitch (positive = nose down)
aims at the structure at the camera's height, clamped inside the structure (basin: + 8° down), or is held fixed
(``pitch_deg``: an ROV flying level at every depth); small
roll/pitch/yaw and position wobble (sums of random sinusoids) make it look like a real ROV. Times in s.
Basin lanes: 3.5 m at 0.30 m/s mean (≈ 12 s per lane), 2.5 m from the face; pillar lanes: 200° arcs at
1 m from the surface, 0.20 m/s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nvsaug.geometry import yaw_pitch_roll_to_quat
from nvsaug.synth.scene import Scene


@dataclass
class Wobble:
    amp: np.ndarray  # (K,)
    freq: np.ndarray  # (K,) Hz
    phase: np.ndarray  # (K,)

    @staticmethod
    def random(rng: np.random.Generator, amplitude: float, k: int = 3, fmin: float = 0.04, fmax: float = 0.4) -> "Wobble":
        a = rng.uniform(0.5, 1.0, k)
        return Wobble(amplitude * a / a.sum(), rng.uniform(fmin, fmax, k), rng.uniform(0, 2 * np.pi, k))

    def __call__(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, float)[..., None]
        return (self.amp * np.sin(2 * np.pi * self.freq * t + self.phase)).sum(-1)


class Trajectory:
    """``pose(t)`` → body position (N,3) and orientation quaternion (N,4) in ENU for times t (s)."""

    def __init__(self, scene: Scene, depth: float, rng: np.random.Generator, t_start: float = -1.0,
                 pitch_deg: float | None = None):
        self.scene, self.depth, self.t_start = scene, float(depth), t_start
        self.fixed_pitch = None if pitch_deg is None else np.radians(float(pitch_deg))  # None: aim at the structure
        bmin, bmax = scene.bounds_min, scene.bounds_max
        self.standoff = scene.standoff
        if scene.name == "basin":
            self.lane_len = float(bmax[1] - bmin[1]) - 1.2
            self.speed = 0.30
            self.x_face = float(bmin[0])
            self.base_pitch = np.radians(8.0)  # a little nose-down: structure + textured floor in view
        else:
            self.radius = float(0.5 * (bmax[0] - bmin[0])) + scene.standoff
            self.lane_len = self.radius * np.radians(200.0)
            self.speed = 0.20
            self.base_pitch = 0.0
        self.lane_T = self.lane_len / self.speed
        self.dz_amp = 0.35
        self.z_lo = float(bmin[2]) + 0.6
        self.z_hi = float(bmax[2]) - 0.6
        deg = np.radians
        self.w_roll = Wobble.random(rng, deg(1.5))
        self.w_pitch = Wobble.random(rng, deg(1.2))
        self.w_yaw = Wobble.random(rng, deg(2.5))
        self.w_pos = [Wobble.random(rng, 0.04, fmax=0.2) for _ in range(3)]
        self.w_range = Wobble.random(rng, 0.15, fmax=0.1)  # standoff breathing
        self.s0 = 0.3  # start a third into the first lane (not at rest)

    def lane_offsets(self, k: np.ndarray) -> np.ndarray:
        return self.dz_amp * np.round(np.sin(np.asarray(k) * np.pi / 2.0))

    def _lane(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = (np.asarray(t, float) - self.t_start) / self.lane_T + self.s0
        k = np.floor(s)
        f = s - k
        # along-lane coordinate: even lanes go +, odd lanes go −
        u = -0.5 * self.lane_len * np.cos(np.pi * f) * np.where(k % 2 == 0, 1.0, -1.0)
        a = np.clip((f - 0.8) / 0.2, 0.0, 1.0)
        a = a * a * (3 - 2 * a)
        dz = self.lane_offsets(k) * (1 - a) + self.lane_offsets(k + 1) * a
        return u, dz

    def pose(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, float)
        u, dz = self._lane(t)
        rng_off = self.w_range(t)
        z = self.depth + dz + self.w_pos[2](t)
        if self.scene.name == "basin":
            horiz = self.standoff + rng_off
            x = self.x_face - horiz + self.w_pos[0](t)
            y = u + self.w_pos[1](t)
            yaw = np.zeros_like(t)
        else:
            r = self.radius + 0.3 * rng_off
            phi = -np.pi / 2 + u / self.radius
            x = r * np.cos(phi) + self.w_pos[0](t)
            y = r * np.sin(phi) + self.w_pos[1](t)
            yaw = phi + np.pi
            horiz = r - (self.radius - self.standoff)
        if self.fixed_pitch is None:
            z_t = np.clip(z, self.z_lo, self.z_hi)
            pitch = np.arctan2(z - z_t, horiz) + self.base_pitch + self.w_pitch(t)
        else:
            pitch = self.fixed_pitch + self.w_pitch(t)
        q = yaw_pitch_roll_to_quat(yaw + self.w_yaw(t), pitch, self.w_roll(t))
        return np.stack([x, y, z], -1), q
