"""The options of ``rlihf train`` and the config that names a training run (kept apart from the
stage so that the CLI and the sweep's planner read them without torch or SB3)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from rlihf_cli.errors import BadInput
from rlihf_cli.rl.feedback import SCHEDULES, WeightSchedule
from rlihf_cli.rl.reward import TRAINING_REWARDS
from rlihf_cli.rl.sac_settings import SACSettings
from rlihf_cli.sim.env import TaskConfig
from rlihf_cli.sim.observer import ObserverConfig
from rlihf_cli.sim.rewards import without_shaping


@dataclass(frozen=True)
class TrainConfig:
    reward: str
    """sparse, dense or rlihf."""
    subject: str | None = None
    """Whose EEG gives the feedback (rlihf only)."""
    seed: int = 0
    steps: int = 150_000
    eval_every: int = 10_000
    """Checkpoint interval in steps (the evaluation stage rolls every checkpoint out)."""
    w_hf: float = 0.1
    """Weight of the human feedback (rlihf); the start weight of a linear schedule."""
    w_hf_schedule: str = "constant"
    w_hf_end: float | None = None
    """Final weight of a linear schedule."""
    sac: SACSettings = field(default_factory=SACSettings)
    task: TaskConfig = field(default_factory=TaskConfig)
    observer: ObserverConfig = field(default_factory=ObserverConfig)

    def check(self) -> None:
        if self.reward not in TRAINING_REWARDS:
            raise BadInput(f"--reward must be one of {', '.join(TRAINING_REWARDS)}, not {self.reward!r}.")
        if self.reward == "rlihf" and not self.subject:
            raise BadInput("--reward rlihf needs --subject: whose EEG gives the feedback.")
        if self.reward != "rlihf" and self.subject:
            raise BadInput(f"--subject is only used with --reward rlihf, not with --reward {self.reward}.")
        if self.steps < 1 or self.eval_every < 1:
            raise BadInput(f"--steps ({self.steps}) and --eval-every ({self.eval_every}) must be at least 1.")
        if self.steps < self.eval_every:
            raise BadInput(f"--steps {self.steps} is below --eval-every {self.eval_every}: the run would have no checkpoint to evaluate.")
        for name, value in (("--w-hf", self.w_hf), ("--w-hf-end", self.w_hf_end)):
            if value is not None and not 0.0 <= value <= 10.0:
                raise BadInput(f"{name} must lie in [0, 10], not {value}.")
        if self.reward == "rlihf":
            # w_hf * (1 - p_error) is paid on every step and success ends the episode: above this bound
            # the discounted feedback of never finishing, w_hf / (1 - gamma), beats the success bonus.
            bound = (1.0 - self.sac.gamma) * self.task.rewards.success_bonus
            heaviest = max(self.w_hf, self.w_hf_end if self.w_hf_end is not None else self.w_hf)
            if heaviest > bound:
                raise BadInput(
                    f"--w-hf {heaviest:g} is above (1 - gamma) x success bonus = {bound:g}: a policy would earn more feedback "
                    "by never placing the can than by placing it; lower the weight or --gamma."
                )
        if self.w_hf_schedule not in SCHEDULES:
            raise BadInput(f"--w-hf-schedule must be one of {', '.join(SCHEDULES)}, not {self.w_hf_schedule!r}.")
        if self.w_hf_schedule == "linear" and self.w_hf_end is None:
            raise BadInput("--w-hf-schedule linear needs --w-hf-end, the weight at the end of training.")
        if self.sac.learning_rate <= 0 or self.sac.batch_size < 1 or not 0 < self.sac.gamma <= 1 or not 0 < self.sac.tau <= 1:
            raise BadInput("SAC settings out of range: --lr and --batch-size must be positive, --gamma and --tau in (0, 1].")
        if self.sac.demos < 0:
            raise BadInput(f"--demos must be 0 or more expert episodes, not {self.sac.demos}.")
        if not 0.0 <= self.sac.expert_starts <= 1.0:
            raise BadInput(f"--expert-starts must be a share of episodes in [0, 1], not {self.sac.expert_starts}.")
        if self.sac.ent_coef != "auto" and not self.sac.ent_coef.startswith("auto_"):
            try:
                float(self.sac.ent_coef)
            except ValueError:
                raise BadInput(f"--ent-coef must be 'auto', 'auto_<start>' or a number, not {self.sac.ent_coef!r}.") from None

    def as_key_config(self) -> dict:
        """The config that names the artefact: the feedback weights only where they matter."""
        config = asdict(self)
        if self.reward != "dense":  # so that a change to the shaping keeps sparse and RLIHF runs cached
            config["task"]["rewards"] = without_shaping(config["task"]["rewards"])
        if self.reward != "rlihf":
            config.update(w_hf=None, w_hf_schedule=None, w_hf_end=None)
        elif self.w_hf_schedule == "constant":
            config.update(w_hf_end=None)
        return config | {"algorithm": "SAC (stable-baselines3)"}

    def schedule(self) -> WeightSchedule:
        return WeightSchedule(self.w_hf_schedule, self.w_hf, self.w_hf if self.w_hf_end is None else self.w_hf_end, self.steps)
