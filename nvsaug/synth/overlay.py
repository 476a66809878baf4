"""Static overlays of a synthetic run (``nvsaug synth --overlay``): what ``nvsaug ingest``'s mask must find.

Two things that stay put in image space while the scene moves (neither is in the ground truth):

* a burned-in clock, as ROV and IP cameras write it: ``YYYY-MM-DD HH:MM:SS.cc`` of the frame's stamp (UTC) in
  white ``cv2.FONT_HERSHEY_SIMPLEX`` on an opaque dark box (RGB 16, 16, 16) in the top-left corner, drawn after
  the sensor noise (digital, before JPEG). The digits change every frame, the box and the separators do not;
* a fixed occluder: a grey vehicle part (a skid bar with a shaded metal gradient) entering from the bottom-right
  corner, and a tether stub (a dark cable, 4 % of the width thick) hanging from the top edge at 75 % of the width.
  Both are lit like the scene (they follow the frame's brightness drift and get the sensor noise).

:func:`overlay_regions` gives the true pixel sets (the clock's box and the occluder), for tests and benchmarks.
"""

from __future__ import annotations

from datetime import datetime, timezone

import numpy as np


def clock_text(t_ns: int) -> str:
    dt = datetime.fromtimestamp(int(t_ns) // 1_000_000_000, tz=timezone.utc)
    return dt.strftime("%Y-%m-%d %H:%M:%S") + f".{(int(t_ns) // 10_000_000) % 100:02d}"


def _clock_layout(width: int, height: int):
    import cv2

    scale = max(0.3, width / 900.0)
    thick = max(1, int(round(scale * 1.6)))
    (tw, th), base = cv2.getTextSize("0000-00-00 00:00:00.00", cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    m = max(2, width // 80)   # margin to the image edge
    pad = max(2, th // 3)
    box = (m, m, m + tw + 2 * pad, m + th + base + 2 * pad)   # x0, y0, x1, y1 (exclusive)
    return scale, thick, box, (m + pad, m + pad + th)


def _occluder_masks(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(vehicle part, tether stub) as bool (H, W)."""
    import cv2

    W, H = width, height
    part = np.zeros((H, W), np.uint8)
    poly = np.array([[0.62 * W, H], [0.80 * W, 0.80 * H], [W, 0.70 * H], [W, H]], np.int32)
    cv2.fillPoly(part, [poly], 1)
    tether = np.zeros((H, W), np.uint8)
    ys = np.arange(0, int(0.32 * H) + 1)
    xs = 0.75 * W + 0.03 * W * np.sin(np.pi * ys / (0.32 * H))
    cv2.polylines(tether, [np.stack([xs, ys], -1).astype(np.int32)[:, None, :]], False, 1,
                  max(2, int(round(0.04 * W))))
    return part.astype(bool), tether.astype(bool)


def overlay_regions(width: int, height: int) -> dict[str, np.ndarray]:
    """True overlay pixels: ``clock`` (its box), ``occluder`` (vehicle part + tether), bool (H, W) each."""
    _, _, (x0, y0, x1, y1), _ = _clock_layout(width, height)
    clock = np.zeros((height, width), bool)
    clock[y0:y1, x0:x1] = True
    part, tether = _occluder_masks(width, height)
    return {"clock": clock, "occluder": part | tether}


class Overlay:
    def __init__(self, width: int, height: int):
        self.W, self.H = width, height
        self.part, self.tether = _occluder_masks(width, height)
        yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
        shade = 0.35 + 0.25 * np.cos((xx * 0.9 + yy * 0.5) / max(width, 1) * 9.0)   # metal: bands of light
        self.part_rgb = np.stack([shade * 0.95, shade, shade * 1.05], -1)
        self.tether_rgb = np.array([0.10, 0.09, 0.08], np.float32)
        self.scale, self.thick, self.box, self.org = _clock_layout(width, height)

    def occlude(self, rgb: np.ndarray, gain: float, noise_sigma: float, rng: np.random.Generator) -> np.ndarray:
        """uint8 RGB with the vehicle part and the tether drawn in, lit by ``gain`` with the sensor noise."""
        I = rgb.astype(np.float32) / 255.0
        I[self.part] = self.part_rgb[self.part] * np.float32(gain)
        I[self.tether] = self.tether_rgb * np.float32(gain)
        occ = self.part | self.tether
        n = rng.standard_normal((int(occ.sum()), 3)).astype(np.float32)
        I[occ] += n * np.float32(noise_sigma) * np.sqrt(0.5 + np.clip(I[occ], 0, 1))
        return np.clip(np.round(I * 255.0), 0, 255).astype(np.uint8)

    def burn_clock(self, rgb: np.ndarray, t_ns: int) -> np.ndarray:
        """uint8 RGB with the clock burned in (a new array)."""
        import cv2

        out = np.ascontiguousarray(rgb).copy()
        x0, y0, x1, y1 = self.box
        out[y0:y1, x0:x1] = 16
        cv2.putText(out, clock_text(t_ns), self.org, cv2.FONT_HERSHEY_SIMPLEX, self.scale, (255, 255, 255),
                    self.thick, cv2.LINE_AA)
        return out
