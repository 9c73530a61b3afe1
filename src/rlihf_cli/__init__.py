"""rlihf: reinforcement learning from implicit neural feedback."""

__version__ = "0.1.0"
