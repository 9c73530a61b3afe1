"""`rlihf train`: stable-baselines3 SAC in the pick-and-place scene under a sparse, dense or RLIHF reward.

The run lives in the store's work directory until it is finished: a policy snapshot at
every ``eval_every`` mark, and a resume checkpoint (``rl/checkpoint.py``) at the first
episode boundary after each mark, so that running the same command after an interruption
resumes there and ends as if it had never stopped. The hooks into SB3's loop are
callbacks (``rl/callbacks.py``). Only the finished run becomes a ``Policy`` artefact:
every snapshot, the final model, the episode log and a summary of the decoder's feedback.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import asdict
from pathlib import Path
from typing import Callable

import numpy as np

from rlihf_cli.artefacts import Decoder, EpochSet, Policy, match_subject
from rlihf_cli.errors import BadInput
from rlihf_cli.durable import replace_atomically
from rlihf_cli.faults import crash_point
from rlihf_cli.progress import Progress, Silent
from rlihf_cli.rl.callbacks import Checkpoints, EpisodeLog, ShowProgress, TallyFeedback
from rlihf_cli.rl.checkpoint import ResumeCheckpoints, replay_buffer_sha256, restore_rngs, weights_sha256
from rlihf_cli.rl.demos import add_expert_demos
from rlihf_cli.rl.episode_log import EPISODE_LOG
from rlihf_cli.rl.expert_starts import ExpertStarts
from rlihf_cli.rl.feedback import FEEDBACK_MODES, EpochSampler, FeedbackTally, LookupFeedback, StreamingFeedback
from rlihf_cli.rl.reward import TrainingReward
from rlihf_cli.rl.train_config import TrainConfig
from rlihf_cli.sim.env import make_env
from rlihf_cli.store import Store, artefact_key


class Run:
    """One training run in its work directory: start or resume, train, checkpoint, export.

    A run killed at any moment and started again resumes from its last checkpoint and ends
    with the same episode log, replay buffer and weights as a run never interrupted (same
    threads); ``resumed_from`` records where it resumed.
    """

    def __init__(self, config: TrainConfig, work: Path, feedback: dict | None, threads: int, tensorboard: Path | None,
                 device: str = "auto"):
        self.config, self.work, self.threads, self.tensorboard, self.device = config, work, threads, tensorboard, device
        self.snapshots = work / "snapshots"
        self.resume = ResumeCheckpoints(work / "resume")
        self.live = feedback.get("live") if feedback else None  # --feedback lsl: rlihf_cli/live/path.py
        env = make_env(config.task, reward="sparse" if config.reward == "rlihf" else config.reward)
        if self.live is not None:
            env = self.live.pace(env)
        self.starts = env = ExpertStarts(env, config.sac.expert_starts, config.seed)
        if self.live is not None:
            self.env = self.live.wrap(env, config.observer, config.schedule())
        else:
            sampler, channel = (feedback["sampler"], feedback["channel"]) if feedback else (None, None)
            self.env = TrainingReward(env, config.reward, config.observer, sampler, channel, config.schedule() if feedback else None)
        self.episodes: list[dict] = []
        self.tally = FeedbackTally()
        self.wall_time = 0.0  # seconds of training, summed over every process that worked on the run
        self.checkpoint_time = 0.0  # seconds spent writing checkpoints in this process
        self.demos: dict | None = None  # what add_expert_demos put into the replay buffer
        self.resumed_from: list[int] = []
        self.next_checkpoint = config.eval_every
        self.finished: dict | None = None  # the final state, once training is over
        self._started = time.perf_counter()

    @property
    def eval_every(self) -> int:
        return self.config.eval_every

    def _mark_after(self, step: int) -> int:
        """The first --eval-every mark after ``step``: where the next checkpoint is due."""
        return (step // self.config.eval_every + 1) * self.config.eval_every

    # -- state ---------------------------------------------------------------------------------

    def state(self, model) -> dict:
        """The run's own part of a checkpoint (SB3 saves the model's)."""
        live = {"live": self.live.state()} if self.live is not None else {}
        return live | {
            "step": int(model.num_timesteps),
            "episode": self.starts.episode - 1,  # the episode under way starts again from its own seed
            "w_hf_clock": self.env.steps,
            "sampler": self.env.sampler.state() if self.env.sampler is not None else None,
            "feedback": self.env.feedback.state() if self.env.feedback is not None else None,
            "tally": self.tally.counts,
            "wall_time_s": self.wall_time + (time.perf_counter() - self._started),
            "demos": self.demos,
            "resumed_from": self.resumed_from,
        }

    def model(self):
        """SAC for this run: resumed from the latest checkpoint, or new (with the expert's demos)."""
        from stable_baselines3 import SAC

        tensorboard = str(self.tensorboard) if self.tensorboard else None
        latest = self.resume.latest()
        if latest is not None:
            return self._resume(latest, tensorboard)
        config = self.config
        capacity = config.steps + config.sac.demos * config.task.scene.horizon
        kwargs = config.sac.sb3_kwargs(capacity) | (self.live.sac_kwargs() if self.live is not None else {})
        model = SAC("MlpPolicy", self.env, seed=config.seed, verbose=0, tensorboard_log=tensorboard, device=self.device, **kwargs)
        if config.sac.demos:
            with self.starts.paused():
                self.demos = add_expert_demos(model, self.env, config.sac.demos, config.seed)
            self.env.steps = 0  # the w_hf schedule's clock counts training steps only
        return model

    def _resume(self, checkpoint, tensorboard):
        from stable_baselines3 import SAC

        state = checkpoint.state
        model = SAC.load(checkpoint.model_path, env=self.env, force_reset=False, tensorboard_log=tensorboard, device=self.device)
        self.episodes = checkpoint.episodes()
        self.tally = FeedbackTally(state["tally"])
        self.wall_time = float(state["wall_time_s"])
        self.demos = state["demos"]
        self.resumed_from = [*state["resumed_from"], state["step"]]
        if state.get("finished"):
            self.finished = state
            return model
        model.load_replay_buffer(checkpoint.buffer_path)
        self.env.steps = state["w_hf_clock"]
        if self.env.sampler is not None:
            self.env.sampler.restore(state["sampler"])
            self.env.feedback.restore(state["feedback"])
        if self.live is not None:
            self.live.restore(state["live"], self.env)
        self.starts.episode = state["episode"]
        observation = model.env.reset()  # the episode under way, from its own seed
        if not np.array_equal(observation, model._last_obs):
            raise RuntimeError(f"checkpoint {checkpoint.directory}: the scene did not start episode {state['episode']} as recorded")
        restore_rngs(model, checkpoint.rngs())
        self.next_checkpoint = self._mark_after(state["step"])
        return model

    # -- saving --------------------------------------------------------------------------------

    def snapshot(self, model, step: int) -> None:
        """The policy at ``step`` (weights only), for evaluation."""
        self.snapshots.mkdir(parents=True, exist_ok=True)
        with replace_atomically(self.snapshots / f"step_{step:07d}.zip") as tmp:
            model.save(tmp)

    def checkpoint(self, model) -> None:
        if self.live is not None:
            self.live.drain(model)  # no transition goes into a checkpoint without its reward
        tick = time.perf_counter()
        self.resume.write(model, self.state(model), self.episodes)
        self.next_checkpoint = self._mark_after(model.num_timesteps)
        self.checkpoint_time += time.perf_counter() - tick

    # -- training ------------------------------------------------------------------------------

    def train(self, progress: Progress, on_step: Callable[[int], None] | None = None):
        import torch
        from stable_baselines3.common.callbacks import CallbackList

        torch.set_num_threads(self.threads)
        model = self.model()
        config = self.config
        if self.finished:
            progress.note("the run had finished training when it was interrupted; storing it")
            return model
        done = int(model.num_timesteps)
        if self.resumed_from:
            progress.note(f"resuming from the checkpoint at step {done} ({len(self.episodes)} episodes logged)")
        elif self.demos:
            d = self.demos
            progress.note(f"replay buffer starts with {d['episodes']} expert episodes ({d['transitions']} transitions, {d['successes']} placed the can)")
        progress.start(f"SAC {config.reward}", config.steps, unit="steps", done=done)
        self._started = time.perf_counter()
        if self.live is not None:
            logs = self.live.callbacks(self, progress, f"SAC {config.reward}")
        else:
            logs = [EpisodeLog(self.episodes, progress, f"SAC {config.reward}"), TallyFeedback(self.tally)]
        callbacks = CallbackList([*logs, ShowProgress(progress, on_step), Checkpoints(self)])
        model.learn(config.steps - done, callback=callbacks, reset_num_timesteps=not done, tb_log_name=f"sac_{config.reward}")
        if self.live is not None:
            self.live.drain(model)
        self.wall_time += time.perf_counter() - self._started
        self._started = time.perf_counter()
        self.snapshot(model, config.steps)
        tick = time.perf_counter()
        final = self.state(model) | {
            "finished": True, "replay_buffer_sha256": replay_buffer_sha256(model.replay_buffer),
            "wall_time_s": self.wall_time,
        }
        self.resume.write(model, final, self.episodes, with_buffer=False)
        self.checkpoint_time += time.perf_counter() - tick
        crash_point("train:finished")
        self.finished = final
        return model

    def export(self, model, staging: Path) -> dict:
        (staging / Policy.CHECKPOINTS).mkdir()
        for path in sorted(self.snapshots.glob("step_*.zip")):
            shutil.copyfile(path, staging / Policy.CHECKPOINTS / path.name)
        shutil.copyfile(self.resume.latest().model_path, staging / Policy.FINAL)
        EPISODE_LOG.write(staging / Policy.EPISODES, self.episodes)
        feedback = self.tally.summary() if self.config.reward == "rlihf" else None
        (staging / Policy.FEEDBACK).write_text(json.dumps(feedback, indent=2) + "\n")
        if self.live is not None:
            self.live.export(staging)
        last = self.episodes[-10:]
        wall = self.finished["wall_time_s"]
        return {
            "reward": self.config.reward,
            "subject": self.config.subject,
            "seed": self.config.seed,
            "steps": self.config.steps,
            "episodes": len(self.episodes),
            "checkpoints": len(list(self.snapshots.glob("step_*.zip"))),
            "last_10_success_rate": round(float(np.mean([r["success"] for r in last])), 3) if last else None,
            "train_wall_time_s": round(wall, 1),
            "steps_per_s": round(self.config.steps / wall, 1) if wall else None,
            "checkpoint_time_s": round(self.checkpoint_time, 2),
            "threads": self.threads,
            "device": str(model.device),
            "online_accuracy": feedback["online_accuracy"] if feedback else None,
            "demos": self.demos,
            "resumed_from": self.resumed_from,
            "replay_buffer_sha256": self.finished["replay_buffer_sha256"],
            "weights_sha256": weights_sha256(model),
        }


def _feedback_path(config: TrainConfig, epochs: EpochSet, decoder: Decoder, mode: str, live=None, progress: Progress | None = None) -> dict:
    subject = match_subject(config.subject, epochs.subjects, f"--subject: epoch set {epochs.key[:12]}")
    match_subject(subject, decoder.folds, f"--subject: decoder {decoder.key[:12]} (its folds)")
    decoder.check_compatible(epochs)
    from rlihf_cli.eeg.leakage import check_no_leakage
    check_no_leakage(decoder, epochs, subject)  # the fold must not have been trained on this subject's recordings
    data = epochs.subject(subject)
    fold = decoder.fold(subject)
    sfreq = float(epochs.attrs["sfreq"])
    if mode == "lsl":
        from rlihf_cli.live.online import Preprocessing
        from rlihf_cli.live.path import LivePath

        pre = Preprocessing.of_epochs(epochs.attrs, f"epoch set {epochs.key[:12]}")
        path = LivePath(live, fold, pre, "", config.task.scene.control_freq, note=(progress or Silent()).note)
        return {"subject": subject, "sampler": None, "channel": None, "live": path}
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
    live=None,
    tensorboard: Path | None = None,
    progress: Progress | None = None,
    on_step: Callable[[int], None] | None = None,
    device: str = "auto",
) -> Policy:
    """Train (or resume, or reuse) one SAC run and store its Policy artefact.

    ``threads`` and ``device`` are execution settings: recorded in the summary, not in the key."""
    progress = progress or Silent()
    config.check()
    if threads < 1:
        raise BadInput(f"--threads must be at least 1, not {threads}.")
    check_device(device)
    if feedback_mode not in FEEDBACK_MODES:
        raise BadInput(f"--feedback must be one of {', '.join(FEEDBACK_MODES)}, not {feedback_mode!r}.")
    if feedback_mode == "lsl":
        if config.reward != "rlihf":
            raise BadInput(f"--feedback lsl gives the rlihf reward its EEG; it does not apply to --reward {config.reward}.")
        if live is None:
            raise BadInput("--feedback lsl needs --eeg-stream NAME, the LSL stream of the EEG amplifier (or of rlihf play-eeg).")
        live.check()
    if tensorboard is not None:
        try:
            import tensorboard as _  # noqa: F401
        except ImportError:
            raise BadInput("--tensorboard needs the tensorboard package: pip install tensorboard.") from None
    feedback, inputs = None, {}
    if config.reward == "rlihf":
        if epochs is None or decoder is None:
            raise BadInput("--reward rlihf needs an epoch set and a decoder in the store; run `rlihf preprocess` and `rlihf pretrain-decoder`.")
        feedback = _feedback_path(config, epochs, decoder, feedback_mode, live, progress)
        config = TrainConfig(**{**config.__dict__, "subject": feedback["subject"]})
        inputs = {"epochs": epochs.key, "decoder": decoder.key}
    path = feedback.get("live") if feedback else None
    if path is None:
        return _produce(config, store, feedback, feedback_mode, inputs, config.as_key_config(), threads, tensorboard, progress, on_step, device)
    path.connect()  # a missing or mismatched stream is bad input, before anything is made
    try:
        key_config = config.as_key_config() | {"feedback": path.key_config()}
        path.feedback.run = artefact_key(Policy.kind, Policy.schema_version, key_config, inputs)[:12]
        return _produce(config, store, feedback, feedback_mode, inputs, key_config, threads, tensorboard, progress, on_step, device)
    finally:
        path.close()


DEVICES = ("auto", "cpu", "cuda")


def check_device(device: str) -> None:
    """``auto`` trains on a GPU where torch sees one; ``cuda`` insists on one."""
    if device not in DEVICES:
        raise BadInput(f"--device must be one of {', '.join(DEVICES)}, not {device!r}.")
    if device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise BadInput("--device cuda: torch sees no CUDA GPU on this machine; use --device auto or cpu.")


def _produce(config, store, feedback, feedback_mode, inputs, key_config, threads, tensorboard, progress, on_step, device) -> Policy:
    live = feedback.get("live") if feedback else None

    def build(staging: Path, work: Path) -> dict:
        work.mkdir(parents=True, exist_ok=True)
        training = Run(config, work, feedback, threads, tensorboard, device)
        try:
            model = training.train(progress, on_step)
            summary = training.export(model, staging) | {"feedback_mode": feedback_mode if feedback else None}
            return summary | (live.summary() if live is not None else {})
        finally:
            training.env.close()

    directory, reused = store.produce(
        Policy.kind, Policy.schema_version, key_config, inputs, build,
        full_config=asdict(config) | ({"feedback": key_config["feedback"]} if live is not None else {}),
        on_wait=lambda: progress.note("another process is training this policy; waiting for it"),
    )
    return Policy.load(directory, reused)
