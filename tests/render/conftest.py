"""Shared fixtures of the render tests: a tiny analytic scene and a tiny field trained on it once."""

import shutil

import pytest

from nvsaug.render.config import preset


@pytest.fixture(scope="session")
def ext():
    """The compiled kernels (hash grid, march, composite); skipped without a C++ compiler, failed if one exists."""
    from nvsaug.render._ext import build_error, load_hashgrid_ext

    e = load_hashgrid_ext()
    if e is None:
        if shutil.which("c++") is None and shutil.which("g++") is None:
            pytest.skip(f"no C++ compiler: fused kernel not built ({build_error()})")
        pytest.fail(f"a compiler exists but the fused kernel did not build: {build_error()}")
    return e

# the toy scene is in air and lit evenly: no water medium and no camera lamp (their own tests opt in)
TINY = dict(water_medium=False, lamp=False, levels=4, log2_table_size=12, base_resolution=8, max_resolution=96, hidden_dim=32, colour_hidden_dim=32,
            colour_layers=1, appearance_dim=4, grid_resolution=32, coarse_steps_inner=48, fine_samples=16,
            rays_per_batch=512, grid_warmup_steps=32, grid_update_every=8, eval_every=0, checkpoint_every=0,
            holdout_every=0, lr=2e-2, lr_final=2e-3)


# The session's tiny field: 200 steps at lr 2e-2 fit the sphere (depth error ~2 %) but leave the basin walls
# as fog spread behind them (accumulation 0.97, depth std ~5 m, median depth error 20-35 % on some views):
# training had not converged (train PSNR still rising ~1 dB per 40 steps). 300 steps at lr 4e-2 → 4e-3 turn
# the walls into surfaces; the quality thresholds in test_field.py are unchanged.
TINY_FIELD = dict(max_iters=300, lr=4e-2, lr_final=4e-3)


def tiny_conf(**kw):
    return preset("cpu-fast", **{**TINY, **kw})


@pytest.fixture(scope="session")
def toy_scene(tmp_path_factory):
    from tests.toys.toyscene import write_toy_dataset

    return write_toy_dataset(tmp_path_factory.mktemp("toy") / "scene", n=12, width=32, height=24)


@pytest.fixture(scope="session")
def tiny_field(toy_scene, tmp_path_factory):
    from nvsaug.render.api import train_field

    out = tmp_path_factory.mktemp("field") / "FIELD"
    train_field(tiny_conf(**TINY_FIELD), toy_scene, out, progress=False)
    return out
