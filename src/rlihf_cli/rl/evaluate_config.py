"""The options of ``rlihf evaluate`` that name an evaluation (kept apart from the stage so that the CLI reads its defaults cheaply)."""

from __future__ import annotations

from dataclasses import dataclass

from rlihf_cli.errors import BadInput


@dataclass(frozen=True)
class EvaluationConfig:
    rollouts: int = 5
    """Episodes per checkpoint."""
    seed_base: int = 1_000_000
    """Evaluation episode i of every checkpoint starts from seed seed_base + i (training seeds are small)."""

    def check(self) -> None:
        if self.rollouts < 1:
            raise BadInput(f"--rollouts must be at least 1, not {self.rollouts}.")
