"""Shared test set-up. Stage fixtures live in tests/fixtures_<stage>.py (registered below)."""

import os

# Headless rendering for pyrender (see docs/setup.md); set before any OpenGL import.
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

# torchvision before any OpenGL/Mesa import (see nvsaug/gl.py: the reverse order segfaults).
import torch  # noqa: E402,F401
import torchvision  # noqa: E402,F401

pytest_plugins = ["tests.fixtures_synth", "tests.fixtures_ingest"]
