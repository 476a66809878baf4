"""``nvsaug synth --transients``: fish, particles and a tether in the frames, never in the ground truth."""

import numpy as np

from nvsaug.synth import SynthConfig, main
from nvsaug.synth.transients import TransientConfig, Transients


def _frames(run):
    import cv2

    return np.stack([cv2.imread(str(p))[..., ::-1] for p in sorted((run / "frames").glob("*.jpg"))]).astype(np.int16)


def test_transients_change_a_few_pixels_per_frame_and_not_the_truth(tmp_path):
    base = dict(seconds=2.0, width=96, height=72, format="csv", noise_sigma=0.0)
    clean = main(SynthConfig(**base), tmp_path / "clean", progress=False)
    dirty = main(SynthConfig(transients=True, **base), tmp_path / "dirty", progress=False)
    assert (clean / "gt_camera_poses.csv").read_bytes() == (dirty / "gt_camera_poses.csv").read_bytes()
    a, b = _frames(clean), _frames(dirty)
    changed = (np.abs(a - b).max(-1) > 40).mean(axis=(1, 2))
    assert changed.max() > 0.002                      # transients are there
    assert changed.mean() < 0.1                       # and they stay transients
    assert len(set(np.round(changed, 4))) > 3         # they move from frame to frame


def test_fish_move_and_tether_is_dark():
    t = Transients(120, 90, 50, np.random.default_rng(1), TransientConfig(n_fish=2, n_particles=0, tether_share=1.0))
    img = np.full((90, 120, 3), 0.5, np.float32)
    masks = [np.abs(t.apply(img, k) - img).max(-1) > 0.05 for k in range(50)]
    assert all(m.any() for m in masks)                # the tether is in every frame
    dark = t.apply(img, 0).min(-1) < 0.15
    assert dark.any()
    assert not all((masks[0] == m).all() for m in masks[1:])
