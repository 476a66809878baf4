"""nvsaug: novel-view-synthesis augmentation of underwater mapping runs."""
from nvsaug._malloc import keep_freed_memory
from nvsaug._openmp import set_wait_policy

# before torch loads OpenMP (the CLI imports nvsaug first): a short spin on idle cores, PASSIVE beside other work
set_wait_policy()
# freed blocks stay in the process, not faulted in again by the next step (glibc; a user's own settings win)
keep_freed_memory()

__version__ = "0.1.0"
