"""The OpenMP wait policy chosen at import: a short spin on idle cores, PASSIVE beside other work."""

import os
import subprocess
import sys

from nvsaug._openmp import IDLE_SPIN_COUNT, choose_wait_policy, others_running

_PROBE = "import os, nvsaug; print(os.environ.get('GOMP_SPINCOUNT'), os.environ.get('OMP_WAIT_POLICY'))"


def _import_env(**extra) -> list[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY")}
    env.update(extra)
    out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, check=True)
    return out.stdout.split()


def test_policy_follows_the_running_tasks_and_leaves_a_users_choice():
    assert others_running("0.52 0.61 0.70 1/123 4567") == 0
    assert others_running("2.00 1.90 1.50 3/130 4600") == 2
    assert others_running("garbage") is None
    assert choose_wait_policy({}, "0.52 0.61 0.70 1/123 4567") == {"GOMP_SPINCOUNT": IDLE_SPIN_COUNT}
    assert choose_wait_policy({}, "2.00 1.90 1.50 2/130 4600") == {"OMP_WAIT_POLICY": "PASSIVE"}
    assert choose_wait_policy({}, None) == {"OMP_WAIT_POLICY": "PASSIVE"}          # no /proc: the safe choice
    assert choose_wait_policy({"OMP_WAIT_POLICY": "ACTIVE"}, "0 0 0 1/1 1") == {}
    assert choose_wait_policy({"GOMP_SPINCOUNT": "0"}, "0 0 0 1/1 1") == {}


def test_import_sets_one_variable_passive_beside_a_busy_process_and_keeps_the_users():
    spin, passive = _import_env()
    assert (spin, passive) in ((IDLE_SPIN_COUNT, "None"), ("None", "PASSIVE"))   # idle or not, exactly one is set
    assert _import_env(OMP_WAIT_POLICY="ACTIVE") == ["None", "ACTIVE"]
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        assert _import_env() == ["None", "PASSIVE"]
    finally:
        busy.kill()
        busy.wait()
