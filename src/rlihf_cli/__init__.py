"""rlihf: reinforcement learning from implicit neural feedback.

Importing the package registers the scene with gymnasium, so that
``import rlihf_cli; gymnasium.make("rlihf/ClutteredPickPlace-v0")`` works.
"""

__version__ = "0.1.0"


def _register_scene() -> None:
    from rlihf_cli.sim.env import register

    register()


_register_scene()
