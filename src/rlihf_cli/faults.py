"""Crash points for fault-injection tests: a real SIGKILL at a named place in the code.

``RLIHF_CRASH_AT=NAME`` kills the process the first time it passes ``crash_point(NAME)``;
``NAME#N`` kills it the N-th time. Unset (always, outside tests), a crash point costs one
dictionary lookup.
"""

from __future__ import annotations

import os
import signal

ENV = "RLIHF_CRASH_AT"
_passes: dict[str, int] = {}


def crash_point(name: str) -> None:
    """Die here by SIGKILL when ``RLIHF_CRASH_AT`` names this point (and pass)."""
    wanted = os.environ.get(ENV)
    if not wanted:
        return
    target, _, nth = wanted.partition("#")
    if target != name:
        return
    _passes[name] = _passes.get(name, 0) + 1
    if _passes[name] >= int(nth or 1):
        os.kill(os.getpid(), signal.SIGKILL)
