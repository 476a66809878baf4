"""nvsaug: novel-view-synthesis augmentation of underwater mapping runs."""
from nvsaug._openmp import set_wait_policy

# before torch loads OpenMP (the CLI imports nvsaug first): a short spin on idle cores, PASSIVE beside other work
set_wait_policy()

__version__ = "0.1.0"
