"""Session fixtures for render-views / merge tests: a tiny trained field and the pillar mesh scene."""

from __future__ import annotations

import pytest

from tests.posegen.scene import write_scene

#: a deliberately small field (4 hash levels, 16³ occupancy grid) that trains in seconds on the toy basin (in air
#: and evenly lit: no water medium, no camera lamp)
TINY_FIELD = dict(water_medium=False, lamp=False, max_iters=30, rays_per_batch=256, levels=4, log2_table_size=12, max_resolution=64,
                  grid_resolution=16, fine_samples=16, coarse_steps_inner=32, hidden_dim=32,
                  colour_hidden_dim=32, checkpoint_every=10_000, eval_every=10_000, threads=2)


@pytest.fixture(scope="session")
def toy_field(tmp_path_factory):
    """(toy dataset folder, trained field folder) from nvsaug.render's analytic toy basin."""
    from nvsaug.render.api import preset, train_field
    from tests.toys.toyscene import write_toy_dataset

    root = tmp_path_factory.mktemp("toyfield")
    ds = write_toy_dataset(root / "toy", n=12, width=32, height=24)
    train_field(preset("cpu-fast", **TINY_FIELD), ds, root / "field", progress=False)
    return ds, root / "field"


@pytest.fixture(scope="session")
def pillar(tmp_path_factory):
    """(scene.ply, camera dataset D1) of the known pillar structure."""
    return write_scene(tmp_path_factory.mktemp("pillar"))
