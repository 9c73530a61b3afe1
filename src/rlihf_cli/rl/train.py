"""`rlihf train`: stable-baselines3 SAC in the pick-and-place scene under a sparse, dense or RLIHF reward.

The run lives in the store's work directory until it is finished: a checkpoint every
``eval_every`` steps (the policy as an SB3 ``.zip``, the replay buffer, the feedback
path's state and the episode log up to that step), so that running the same command
after an interruption resumes at the last checkpoint. Only the finished run becomes a
``Policy`` artefact: every checkpoint, the final model, the episode log and a summary of
the feedback the decoder gave.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from rlihf_cli.artefacts import Decoder, EpochSet, Policy, match_subject
from rlihf_cli.errors import BadInput
from rlihf_cli.progress import Progress, Silent
from rlihf_cli.rl.demos import add_expert_demos
from rlihf_cli.rl.expert_starts import ExpertStarts
from rlihf_cli.rl.feedback import FEEDBACK_MODES, SCHEDULES, EpochSampler, LookupFeedback, StreamingFeedback, WeightSchedule
from rlihf_cli.rl.reward import TRAINING_REWARDS, TrainingReward
from rlihf_cli.rl.sac_settings import SAC_RECORDED_BEFORE, SACSettings
from rlihf_cli.sim.env import TaskConfig, make_env
from rlihf_cli.sim.observer import ObserverConfig
from rlihf_cli.sim.rewards import without_shaping
from rlihf_cli.store import Store, replace_atomically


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
        for name, unused in SAC_RECORDED_BEFORE.items():  # runs without them keep the keys they had before these existed
            if config["sac"][name] == unused:
                del config["sac"][name]
        if self.reward != "dense":  # so that a change to the shaping keeps sparse and RLIHF runs cached
            config["task"]["rewards"] = without_shaping(config["task"]["rewards"])
        if self.reward != "rlihf":
            config.update(w_hf=None, w_hf_schedule=None, w_hf_end=None)
        elif self.w_hf_schedule == "constant":
            config.update(w_hf_end=None)
        return config | {"algorithm": "SAC (stable-baselines3)"}

    def schedule(self) -> WeightSchedule:
        return WeightSchedule(self.w_hf_schedule, self.w_hf, self.w_hf if self.w_hf_end is None else self.w_hf_end, self.steps)


EPISODE_COLUMNS = (
    "episode", "end_step", "steps", "return", "return_sparse", "return_dense", "return_unified", "success",
    "collisions", "min_clearance", "observer_error_fraction", "mean_p_error", "online_accuracy", "w_hf",
    "grasp_steps", "max_can_lift", "expert_steps",
)
"""``grasp_steps``: steps with both finger groups on the can; ``max_can_lift``: the can's highest
point above where it was when the policy took over (metres); ``expert_steps``: steps the scripted
expert ran before the policy took over (``--expert-starts``). Logs written before these existed
leave them empty."""


class FeedbackTally:
    """Running counts of the decoder's online judgements against the observer's labels."""

    def __init__(self, counts: dict | None = None):
        self.counts = counts or {"tp": 0, "tn": 0, "fp": 0, "fn": 0, "p_sum_error": 0.0, "p_sum_correct": 0.0}

    def add(self, error: bool, p_error: float) -> None:
        predicted = p_error >= 0.5
        self.counts[{(True, True): "tp", (False, False): "tn", (False, True): "fp", (True, False): "fn"}[(error, predicted)]] += 1
        self.counts["p_sum_error" if error else "p_sum_correct"] += p_error

    def summary(self) -> dict:
        c = self.counts
        n_error, n_correct = c["tp"] + c["fn"], c["tn"] + c["fp"]
        total = n_error + n_correct

        def ratio(a, b):
            return round(a / b, 4) if b else None

        return {
            "steps": total,
            "online_accuracy": ratio(c["tp"] + c["tn"], total),
            "online_balanced_accuracy": round((c["tp"] / n_error + c["tn"] / n_correct) / 2, 4) if n_error and n_correct else None,
            "mean_p_error_on_error_steps": ratio(c["p_sum_error"], n_error),
            "mean_p_error_on_correct_steps": ratio(c["p_sum_correct"], n_correct),
            "error_steps": n_error,
            "correct_steps": n_correct,
            **{k: c[k] for k in ("tp", "tn", "fp", "fn")},
        }


def _episode_row(episode: int, end_step: int, steps: list[dict]) -> dict:
    feedback = [s["feedback"] for s in steps]
    p = [f["p_error"] for f in feedback if "p_error" in f]
    correct = [(f["p_error"] >= 0.5) == f["error"] for f in feedback if "p_error" in f]
    last = steps[-1]["info"]
    return {
        "episode": episode,
        "end_step": end_step,
        "steps": len(steps),
        "return": sum(s["reward"] for s in steps),
        **{f"return_{m}": sum(s["info"]["rewards"][m] for s in steps) for m in ("sparse", "dense", "unified")},
        "success": bool(last["is_success"]),
        "collisions": sum(bool(s["info"]["in_contact"]) for s in steps),
        "min_clearance": min(s["info"]["min_clearance"] for s in steps),
        "observer_error_fraction": sum(f["error"] for f in feedback) / len(feedback),
        "mean_p_error": float(np.mean(p)) if p else math.nan,
        "online_accuracy": float(np.mean(correct)) if correct else math.nan,
        "w_hf": feedback[-1].get("w_hf", math.nan),
        "grasp_steps": sum(bool(s["info"]["grasped"]) for s in steps),
        "max_can_lift": max(s["info"]["can_pos"][2] for s in steps) - steps[0]["info"]["can_pos"][2],
        "expert_steps": steps[0]["info"].get("expert_steps", 0),
    }


def read_episode_log(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def write_episode_log(path: Path, rows: list[dict]) -> None:
    with replace_atomically(path) as tmp, open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=EPISODE_COLUMNS)
        writer.writeheader()
        writer.writerows(rows)


class Run:
    """One training run in its work directory: build or resume, train, checkpoint, export."""

    def __init__(self, config: TrainConfig, work: Path, feedback: dict | None, threads: int, tensorboard: Path | None):
        self.config, self.work, self.threads = config, work, threads
        self.checkpoints = work / "checkpoints"
        self.state_path = work / "state.json"
        self.replay_path = work / "replay_buffer.pkl"
        self.log_path = work / "episodes.csv"
        env = make_env(config.task, reward="sparse" if config.reward == "rlihf" else config.reward)
        self.starts = env = ExpertStarts(env, config.sac.expert_starts, config.seed)
        sampler, channel = (feedback["sampler"], feedback["channel"]) if feedback else (None, None)
        self.env = TrainingReward(env, config.reward, config.observer, sampler, channel, config.schedule() if feedback else None)
        self.tensorboard = tensorboard
        self.state = json.loads(self.state_path.read_text()) if self.state_path.is_file() else None
        self.episodes = [dict(r) for r in read_episode_log(self.log_path)]
        self.tally = FeedbackTally()
        self.wall_time = 0.0
        self.checkpoint_time = 0.0  # seconds spent writing checkpoints in this process
        self.demos: dict | None = None  # what add_expert_demos put into the replay buffer

    @property
    def resumed_from(self) -> int:
        return int(self.state["step"]) if self.state else 0

    def model(self):
        from stable_baselines3 import SAC

        tensorboard = str(self.tensorboard) if self.tensorboard else None
        if self.state:
            step = self.resumed_from
            model = SAC.load(self.checkpoints / f"step_{step:07d}.zip", env=self.env, tensorboard_log=tensorboard)
            model.load_replay_buffer(self.replay_path)
            self.env.steps = step
            self.starts.reseed(self.config.seed, step)
            if self.env.sampler is not None:
                self.env.sampler.restore(self.state["sampler"])
                self.env.feedback.restore(self.state["feedback"])
            self.tally = FeedbackTally(self.state["tally"])
            self.wall_time = float(self.state["wall_time_s"])
            self.demos = self.state.get("demos")
            self.episodes = [r for r in self.episodes if int(r["end_step"]) <= step]
            model.set_random_seed(self.config.seed + step)  # the resumed part is seeded too
            return model
        config = self.config
        capacity = config.steps + config.sac.demos * config.task.scene.horizon
        model = SAC("MlpPolicy", self.env, seed=config.seed, verbose=0, tensorboard_log=tensorboard, **config.sac.sb3_kwargs(capacity))
        if config.sac.demos:
            with self.starts.paused():
                self.demos = add_expert_demos(model, self.env, config.sac.demos, config.seed)
            self.env.steps = 0  # the w_hf schedule's clock counts training steps only
        return model

    def checkpoint(self, model, step: int, started: float) -> None:
        self.checkpoints.mkdir(parents=True, exist_ok=True)
        model.save(self.checkpoints / f"step_{step:07d}.zip")
        with replace_atomically(self.replay_path) as tmp, open(tmp, "wb") as fh:
            model.save_replay_buffer(fh)
        write_episode_log(self.log_path, self.episodes)
        state = {
            "step": step,
            "sampler": self.env.sampler.state() if self.env.sampler is not None else None,
            "feedback": self.env.feedback.state() if self.env.feedback is not None else None,
            "tally": self.tally.counts,
            "wall_time_s": self.wall_time + (time.perf_counter() - started),
            "demos": self.demos,
        }
        with replace_atomically(self.state_path) as tmp:
            tmp.write_text(json.dumps(state))

    def train(self, progress: Progress, on_step: Callable[[int], None] | None = None):
        import torch
        from stable_baselines3.common.callbacks import BaseCallback

        torch.set_num_threads(self.threads)
        model = self.model()
        config, run = self.config, self
        remaining = config.steps - self.resumed_from
        if self.resumed_from:
            progress.note(f"resuming from the checkpoint at step {self.resumed_from} ({len(self.episodes)} episodes logged)")
        elif self.demos:
            d = self.demos
            progress.note(f"replay buffer starts with {d['episodes']} expert episodes ({d['transitions']} transitions, {d['successes']} placed the can)")
        progress.start(f"SAC {config.reward}", config.steps, unit="steps", done=self.resumed_from)
        started = time.perf_counter()

        class Callback(BaseCallback):
            def __init__(self):
                super().__init__()
                self.steps: list[dict] = []

            def _on_step(self) -> bool:
                info = self.locals["infos"][0]
                feedback = info["feedback"]
                self.steps.append({"reward": feedback["reward"], "info": info, "feedback": feedback})
                if "p_error" in feedback:
                    run.tally.add(feedback["error"], feedback["p_error"])
                step = self.num_timesteps
                if self.locals["dones"][0]:
                    row = _episode_row(len(run.episodes) + 1, step, self.steps)
                    run.episodes.append(row)
                    self.steps = []
                    outcome = "success" if row["success"] else "no success"
                    held = f", grasped {row['grasp_steps']} steps, lifted {100 * row['max_can_lift']:.0f} cm" if row["grasp_steps"] else ""
                    start = f" (after {row['expert_steps']} expert steps)" if row["expert_steps"] else ""
                    progress.describe(f"SAC {config.reward} ep {row['episode']}{start}: {row['return']:.1f}, {outcome}{held}")
                progress.advance()
                if on_step is not None:
                    on_step(step)
                if step % config.eval_every == 0 or step == config.steps:
                    tick = time.perf_counter()
                    run.checkpoint(self.model, step, started)
                    run.checkpoint_time += time.perf_counter() - tick
                return True

        model.learn(remaining, callback=Callback(), reset_num_timesteps=not self.resumed_from, tb_log_name=f"sac_{config.reward}")
        self.wall_time += time.perf_counter() - started
        model.save(self.work / "final.zip")
        return model

    def export(self, staging: Path) -> dict:
        (staging / Policy.CHECKPOINTS).mkdir()
        for path in sorted(self.checkpoints.glob("step_*.zip")):
            shutil.copyfile(path, staging / Policy.CHECKPOINTS / path.name)
        shutil.copyfile(self.work / "final.zip", staging / Policy.FINAL)
        write_episode_log(staging / Policy.EPISODES, self.episodes)
        feedback = self.tally.summary() if self.config.reward == "rlihf" else None
        (staging / Policy.FEEDBACK).write_text(json.dumps(feedback, indent=2) + "\n")
        last = self.episodes[-10:]
        return {
            "reward": self.config.reward,
            "subject": self.config.subject,
            "seed": self.config.seed,
            "steps": self.config.steps,
            "episodes": len(self.episodes),
            "checkpoints": len(list(self.checkpoints.glob("step_*.zip"))),
            "last_10_success_rate": round(float(np.mean([str(r["success"]) == "True" for r in last])), 3) if last else None,
            "train_wall_time_s": round(self.wall_time, 1),
            "steps_per_s": round(self.config.steps / self.wall_time, 1) if self.wall_time else None,
            "checkpoint_time_s": round(self.checkpoint_time, 2),
            "threads": self.threads,
            "online_accuracy": feedback["online_accuracy"] if feedback else None,
            "demos": self.demos,
        }


def _feedback_path(config: TrainConfig, epochs: EpochSet, decoder: Decoder, mode: str) -> dict:
    subject = match_subject(config.subject, epochs.subjects, f"--subject: epoch set {epochs.key[:12]}")
    match_subject(subject, decoder.folds, f"--subject: decoder {decoder.key[:12]} (its folds)")
    decoder.check_compatible(epochs)
    from rlihf_cli.eeg.leakage import check_no_leakage
    check_no_leakage(decoder, epochs, subject)  # the fold must not have been trained on this subject's recordings
    data = epochs.subject(subject)
    fold = decoder.fold(subject)
    sfreq = float(epochs.attrs["sfreq"])
    if mode == "lookup":
        channel = LookupFeedback(data.X, fold)
    else:
        channel = StreamingFeedback(data.X, fold, sfreq, config.task.scene.control_freq)
    return {"subject": subject, "sampler": EpochSampler(data.y, seed=config.seed), "channel": channel}


def run(
    config: TrainConfig,
    store: Store,
    epochs: EpochSet | None = None,
    decoder: Decoder | None = None,
    threads: int = 1,
    feedback_mode: str = "streaming",
    tensorboard: Path | None = None,
    progress: Progress | None = None,
    on_step: Callable[[int], None] | None = None,
) -> Policy:
    """Train (or resume, or reuse) one SAC run and store its Policy artefact."""
    progress = progress or Silent()
    config.check()
    if threads < 1:
        raise BadInput(f"--threads must be at least 1, not {threads}.")
    if feedback_mode not in FEEDBACK_MODES:
        raise BadInput(f"--feedback must be one of {', '.join(FEEDBACK_MODES)}, not {feedback_mode!r}.")
    if tensorboard is not None:
        try:
            import tensorboard as _  # noqa: F401
        except ImportError:
            raise BadInput("--tensorboard needs the tensorboard package: pip install tensorboard.") from None
    feedback, inputs = None, {}
    if config.reward == "rlihf":
        if epochs is None or decoder is None:
            raise BadInput("--reward rlihf needs an epoch set and a decoder in the store; run `rlihf preprocess` and `rlihf pretrain-decoder`.")
        feedback = _feedback_path(config, epochs, decoder, feedback_mode)
        config = TrainConfig(**{**config.__dict__, "subject": feedback["subject"]})
        inputs = {"epochs": epochs.key, "decoder": decoder.key}

    def build(staging: Path, work: Path) -> dict:
        work.mkdir(parents=True, exist_ok=True)
        training = Run(config, work, feedback, threads, tensorboard)
        try:
            training.train(progress, on_step)
            return training.export(staging) | {"feedback_mode": feedback_mode if feedback else None}
        finally:
            training.env.close()

    directory, reused = store.produce(
        Policy.kind, Policy.schema_version, config.as_key_config(), inputs, build,
        on_wait=lambda: progress.note("another process is training this policy; waiting for it"),
    )
    return Policy.load(directory, reused)
