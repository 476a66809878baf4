"""nvsaug: novel-view-synthesis augmentation of underwater mapping runs."""
import os

# libgomp's default lets idle OpenMP threads spin. When another process holds one of the cores, the field's
# 2-thread training then waits on a spinning thread at every parallel region. `nvsaug train-field demo_out/recon
# --minutes 1 --threads 2` on 2 cores (2026-12-17): beside one pose-regressor training, 35 steps in 258 s of wall time
# by default and 95 steps in 103 s with PASSIVE; beside a 1-core busy loop, 113 with PASSIVE (91 with
# GOMP_SPINCOUNT=20000); idle, 161 by default and 154 with PASSIVE. It must be set before torch loads OpenMP, hence
# here (the CLI imports nvsaug first); a user's own OMP_WAIT_POLICY wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
