"""Crash points kill the process for real, at the named pass only."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

SCRIPT = "from rlihf_cli.faults import crash_point\nfor i in range(5):\n    print(i, flush=True)\n    crash_point('loop')\n"


def _run(env_value: str | None):
    env = {k: v for k, v in os.environ.items() if k != "RLIHF_CRASH_AT"}
    if env_value is not None:
        env["RLIHF_CRASH_AT"] = env_value
    return subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=60)


def test_unset_never_kills():
    done = _run(None)
    assert done.returncode == 0 and done.stdout.split() == ["0", "1", "2", "3", "4"]


def test_kills_by_sigkill_at_the_named_pass():
    done = _run("loop#3")
    assert done.returncode == -signal.SIGKILL
    assert done.stdout.split() == ["0", "1", "2"]


def test_other_names_pass():
    assert _run("elsewhere").returncode == 0
