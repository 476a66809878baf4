"""How idle OpenMP threads wait, chosen before torch loads OpenMP (``import nvsaug`` does it first).

libgomp lets a thread that finished its share of a parallel region spin for ``GOMP_SPINCOUNT`` iterations before it
sleeps (300,000 by default; 0 with ``OMP_WAIT_POLICY=PASSIVE``). On a virtual machine a sleeping thread's wake-up
goes through the hypervisor, and a training step runs thousands of parallel regions: on 2 idle cores (2026-12-24)
``nvsaug train-field demo_out/recon --iters 400`` took 65.5 s of training with PASSIVE and 35.2 s with
``GOMP_SPINCOUNT=10000``. Beside another busy process spinning steals its core: one training step took 138 ms with
PASSIVE and 537 ms with 10,000 spins beside a 1-core busy loop. So: a short spin when no other task is running at
start, PASSIVE otherwise; a user's own ``OMP_WAIT_POLICY`` or ``GOMP_SPINCOUNT`` wins.
"""

from __future__ import annotations

import os

#: spins before an idle OpenMP thread sleeps, on otherwise idle cores (3,000–10,000 measured alike)
IDLE_SPIN_COUNT = "10000"


def others_running(loadavg: str) -> int | None:
    """Tasks running besides this one, from ``/proc/loadavg`` text (its 4th field: running/total, this process
    included); None when unreadable."""
    try:
        return int(loadavg.split()[3].split("/")[0]) - 1
    except (IndexError, ValueError):
        return None


def choose_wait_policy(environ: dict, loadavg: str | None) -> dict[str, str]:
    """The variables to set: none where the user set either, ``GOMP_SPINCOUNT`` when no other task runs,
    ``OMP_WAIT_POLICY=PASSIVE`` otherwise (or where the load cannot be read)."""
    if "OMP_WAIT_POLICY" in environ or "GOMP_SPINCOUNT" in environ:
        return {}
    if loadavg is not None and others_running(loadavg) == 0:
        return {"GOMP_SPINCOUNT": IDLE_SPIN_COUNT}
    return {"OMP_WAIT_POLICY": "PASSIVE"}


def set_wait_policy() -> None:
    """Set the chosen variables in this process's environment (children inherit them)."""
    try:
        with open("/proc/loadavg") as f:
            loadavg = f.read()
    except OSError:
        loadavg = None
    os.environ.update(choose_wait_policy(os.environ, loadavg))
