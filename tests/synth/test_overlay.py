"""``nvsaug synth --overlay``: the clock shows the frame's time inside its box; the occluder is fixed."""

import numpy as np

from nvsaug.synth.overlay import Overlay, clock_text, overlay_regions


def test_clock_text_is_the_stamp():
    assert clock_text(1_700_000_000_120_000_000) == "2023-11-14 22:13:20.12"


def test_overlay_draws_only_inside_its_regions():
    W, H = 320, 240
    ov = Overlay(W, H)
    reg = overlay_regions(W, H)
    base = np.full((H, W, 3), 128, np.uint8)
    a = ov.burn_clock(ov.occlude(base, 1.0, 0.0, np.random.default_rng(0)), 1_700_000_000_000_000_000)
    b = ov.burn_clock(ov.occlude(base, 1.0, 0.0, np.random.default_rng(0)), 1_700_000_003_370_000_000)
    changed = (a != base).any(-1)
    assert not changed[~(reg["clock"] | reg["occluder"])].any()
    assert changed[reg["occluder"]].mean() > 0.95
    digits = (a != b).any(-1)
    assert digits.any() and not digits[~reg["clock"]].any()   # the clock ticks, nothing else moves
