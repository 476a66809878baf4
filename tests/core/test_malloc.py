"""Freed memory kept in the process: no page faults when a block of the same size is allocated again."""

import os
import subprocess
import sys

import pytest

from nvsaug._malloc import OPT_OUT, wanted

# four 8 MiB arrays allocated, touched and freed together, 20 times (as a training step's tensors are): the minor
# page faults of those rounds
_PROBE = """
import resource, numpy as np, nvsaug
def rounds(n):
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(n):
        arrays = [np.ones(1 << 20) for _ in range(4)]
        del arrays
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
rounds(1)
print(rounds(20))
"""


def _faults(**extra) -> int:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_") and k not in ("GLIBC_TUNABLES", OPT_OUT)}
    env.update(extra)
    out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, check=True)
    return int(out.stdout.split()[-1])


def test_a_users_settings_and_the_opt_out_leave_the_allocator_alone():
    assert wanted({})
    assert not wanted({"MALLOC_TRIM_THRESHOLD_": "0"})
    assert not wanted({"GLIBC_TUNABLES": "glibc.malloc.trim_threshold=0"})
    assert not wanted({OPT_OUT: "system"}) and wanted({OPT_OUT: ""})


def test_import_keeps_freed_blocks_so_a_repeated_allocation_faults_no_page():
    if not sys.platform.startswith("linux"):
        pytest.skip("glibc's allocator: Linux only")
    kept, system = _faults(), _faults(**{OPT_OUT: "system"})
    # glibc's defaults trim the heap's top after each round and fault ≈ 2,000 pages in again (measured 40,586 in
    # the 20 rounds); kept: none
    assert system > 20 * 1000, system
    assert kept < 20 * 50, kept
