"""`import radiant` chooses how OpenMP threads wait, unless the user already did."""

import os
import subprocess
import sys

import radiant

SHOW = "import os, radiant; print(os.environ.get('GOMP_SPINCOUNT'), os.environ.get('OMP_WAIT_POLICY'))"


def _run(env: dict[str, str]) -> str:
    clean = {k: v for k, v in os.environ.items() if k not in ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY")}
    return subprocess.run([sys.executable, "-c", SHOW], env={**clean, **env}, capture_output=True, text=True,
                          check=True).stdout.strip()


def test_a_short_spin_is_set_when_the_user_chose_nothing():
    assert _run({}) == f"{radiant.OMP_SPIN_COUNT} None"


def test_the_users_wait_policy_or_spin_count_is_kept():
    assert _run({"OMP_WAIT_POLICY": "PASSIVE"}) == "None PASSIVE"
    assert _run({"GOMP_SPINCOUNT": "5"}) == "5 None"
