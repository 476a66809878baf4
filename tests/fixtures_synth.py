"""Session fixtures built on nvsaug.synth (owned by the synth stage).

``synth_basin_run``  clear basin, 20 s, 320x240, 10 Hz, ROS1 bag ``run.bag``, seed 0 → run folder Path
``synth_basin_csv``  clear basin as a csv folder (frames/ + csv logs), 3 s, 320x240
``synth_pillar_run`` sea pillar, 4 s, 320x240, ROS2 sqlite3 bag ``bag/``, seed 0
``synth_overlay_run`` clear basin with ``overlay=True`` (burned-in clock + fixed occluder), 4 s, 320x240, csv folder

Each is generated once per test session under pytest's temporary base folder (basin run ≈ 16 s CPU).
"""

from __future__ import annotations

from pathlib import Path

import pytest


def _make(tmp_path_factory, name: str, **kw) -> Path:
    from nvsaug.synth import SynthConfig, main

    root = tmp_path_factory.getbasetemp() / "synth_runs"
    root.mkdir(exist_ok=True)
    return main(SynthConfig(**kw), root / name, progress=False)


@pytest.fixture(scope="session")
def synth_basin_run(tmp_path_factory) -> Path:
    """Clear basin, 20 s at 10 Hz (200 frames), 320x240, ROS1 ``run.bag``, seed 0."""
    return _make(tmp_path_factory, "basin_clear_ros1", scene="basin", seconds=20.0, turbidity="clear",
                 seed=0, width=320, height=240, format="ros1")


@pytest.fixture(scope="session")
def synth_basin_csv(tmp_path_factory) -> Path:
    """Clear basin, 3 s (30 frames), 320x240, csv folder layout, seed 0."""
    return _make(tmp_path_factory, "basin_clear_csv", scene="basin", seconds=3.0, turbidity="clear",
                 seed=0, width=320, height=240, format="csv")


@pytest.fixture(scope="session")
def synth_pillar_run(tmp_path_factory) -> Path:
    """Turbid-sea pillar, 4 s (40 frames), 320x240, ROS2 sqlite3 ``bag/``, seed 0."""
    return _make(tmp_path_factory, "pillar_sea_ros2", scene="pillar", seconds=4.0, turbidity="sea",
                 seed=0, width=320, height=240, format="ros2")


@pytest.fixture(scope="session")
def synth_overlay_run(tmp_path_factory) -> Path:
    """Clear basin with a burned-in clock and a fixed occluder (``--overlay``), 4 s (40 frames), 320x240, csv."""
    return _make(tmp_path_factory, "basin_overlay_csv", scene="basin", seconds=4.0, turbidity="clear",
                 seed=0, width=320, height=240, format="csv", overlay=True)
