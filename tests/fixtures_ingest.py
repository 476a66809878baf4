"""Session fixtures built on nvsaug.ingest (owned by the ingest stage).

``basin_dataset``  ingest (default IngestConfig: 5 Hz, 0.5 s gap) of ``synth_basin_run`` → dataset folder Path
                   (100 frames of the 20 s clear-basin run, JPEG images, poses.csv, sensors.csv,
                   ingest_report.json).
``overlay_dataset`` ingest of ``synth_overlay_run`` (20 frames with the detected ``images_mask.png``).
"""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def basin_dataset(synth_basin_run, tmp_path_factory) -> Path:
    from nvsaug.ingest import IngestConfig, main

    root = tmp_path_factory.getbasetemp() / "ingest_datasets"
    root.mkdir(exist_ok=True)
    return main(IngestConfig(), synth_basin_run, root / "basin", quiet=True)


@pytest.fixture(scope="session")
def overlay_dataset(synth_overlay_run, tmp_path_factory) -> Path:
    from nvsaug.ingest import IngestConfig, main

    root = tmp_path_factory.getbasetemp() / "ingest_datasets"
    root.mkdir(exist_ok=True)
    return main(IngestConfig(), synth_overlay_run, root / "overlay", quiet=True)
