"""Import robosuite without its import-time chatter.

robosuite logs warnings on import (no private macro file, no ``robosuite_models``, no mink
IK) and an info line for every controller file it loads. None of them concern this task,
so a filter on robosuite's own logger drops everything below ERROR; site-packages stay
untouched. Import robosuite through :func:`robosuite` and nowhere else.
"""

from __future__ import annotations

import logging
import os
from types import ModuleType

_LOGGER_NAME = "robosuite_logs"


class _OnlyErrors(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno >= logging.ERROR


def robosuite() -> ModuleType:
    """The robosuite module, imported quietly (robosuite reads ``MUJOCO_GL``; no rendering is needed)."""
    logger = logging.getLogger(_LOGGER_NAME)
    if not any(isinstance(f, _OnlyErrors) for f in logger.filters):
        logger.addFilter(_OnlyErrors())
    os.environ.setdefault("MUJOCO_GL", "egl")
    import robosuite as module

    return module
