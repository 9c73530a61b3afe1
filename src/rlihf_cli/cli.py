"""The ``rlihf`` command line: one thin command per stage, plus the artefact store's tools.

Human output goes to stderr; a stage command prints exactly one line to stdout, the key
of the artefact it produced or reused, so ``KEY=$(rlihf preprocess raw/)`` works.
Exit codes: 0 success, 2 bad input or usage, 1 unexpected internal error.
"""

from __future__ import annotations

import json
import os
import sys
from contextlib import nullcontext
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.table import Table

from rlihf_cli.eeg.decoder_config import DecoderConfig
from rlihf_cli.eeg.preprocess_config import PreprocessConfig
from rlihf_cli.eeg.synth import SynthConfig
from rlihf_cli.errors import BadInput
from rlihf_cli.progress import LineProgress, RichProgress, Silent
from rlihf_cli.rl.evaluate_config import EvaluationConfig
from rlihf_cli.rl.sac_settings import SACSettings
from rlihf_cli.rl.train_config import TrainConfig
from rlihf_cli.sim.scene import SceneConfig
from rlihf_cli.store import DEFAULT_ROOT, Store

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    help="Reinforcement learning from implicit neural feedback: EEG error potentials as reward for a SAC robot arm.",
)
err = Console(stderr=True)

StoreOption = Annotated[
    Path, typer.Option("--store", envvar="RLIHF_STORE", help="Artefact store directory (or set RLIHF_STORE).", show_default=True)
]
QuietOption = Annotated[bool, typer.Option("--quiet", "-q", help="Hide progress bars and tables.")]


def _progress(quiet: bool, unit: str):
    """A rich bar on a terminal; plain lines every 30 s in a log, where a bar would stay blank."""
    if quiet:
        return nullcontext(Silent())
    return RichProgress(err, unit) if err.is_terminal else LineProgress(sys.stderr, unit)


def _emit_key(key: str) -> None:
    sys.stdout.write(key + "\n")
    sys.stdout.flush()


def _summary_text(summary: dict) -> str:
    """The scalar fields of a summary as ``name=value``, for one table cell."""
    return ", ".join(f"{k}={v}" for k, v in summary.items() if isinstance(v, (str, int, float, bool)))


# -- data -----------------------------------------------------------------------------------


@app.command("synth-eeg")
def synth_eeg(
    out_dir: Annotated[Path, typer.Argument(help="Directory to write sub-XX.vhdr/.vmrk/.eeg and ground_truth.json into.")],
    subjects: Annotated[int, typer.Option(help="Number of subjects (one recording each).")] = SynthConfig.subjects,
    minutes: Annotated[float, typer.Option(help="Recording length per subject, in minutes.")] = SynthConfig.minutes,
    seed: Annotated[int, typer.Option(help="Cohort seed; the same seed writes identical bytes.")] = SynthConfig.seed,
    sfreq: Annotated[float, typer.Option(help="Amplifier sampling rate, in Hz.")] = SynthConfig.sfreq,
    overwrite: Annotated[bool, typer.Option(help="Replace a cohort of other settings already in OUT_DIR.")] = False,
    quiet: QuietOption = False,
) -> None:
    """Write the built-in synthetic ErrP cohort as BrainVision files (32 channels, actiChamp layout)."""
    from rlihf_cli.eeg.synth import GROUND_TRUTH_FILE, finished_subjects, synthesise_cohort

    if subjects < 1:
        raise BadInput(f"--subjects {subjects} must be at least 1.")
    if minutes < 0.5:
        raise BadInput(f"--minutes {minutes} must be at least 0.5, enough for trials of both classes.")
    if sfreq < 100:
        raise BadInput(f"--sfreq {sfreq} Hz is too low for EEG; give at least 100 Hz.")
    config = SynthConfig(subjects=subjects, minutes=minutes, seed=seed, sfreq=sfreq)
    if out_dir.exists() and not out_dir.is_dir():
        raise BadInput(f"{out_dir} exists and is not a directory.")
    if out_dir.is_dir() and any(out_dir.iterdir()) and not (out_dir / GROUND_TRUTH_FILE).is_file():
        raise BadInput(f"{out_dir} already holds files that synth-eeg did not write; choose an empty or new directory.")
    done = finished_subjects(out_dir, config)
    if done is None:
        if not overwrite:
            raise BadInput(f"{out_dir} already holds a synthetic cohort with other settings; pass --overwrite or choose another directory.")
        for old in [*out_dir.glob("sub-*.vhdr"), *out_dir.glob("sub-*.vmrk"), *out_dir.glob("sub-*.eeg"), out_dir / GROUND_TRUTH_FILE]:
            old.unlink()
        done = {}
    if len(done) == subjects:
        err.print(f"{out_dir} already holds this cohort (seed {seed}); nothing to do.")
        sys.stdout.write(f"{out_dir}\n")
        return
    if done:
        err.print(f"{out_dir}: keeping {len(done)} subject(s) finished by an earlier, interrupted run.")
    with _progress(quiet, "subjects") as progress:
        progress.start("synthesise", subjects)
        truths = synthesise_cohort(out_dir, config, on_subject=lambda t: progress.advance())
    if not quiet:
        table = Table(title=f"synthetic cohort in {out_dir} (seed {seed})")
        for column in ("subject", "trials", "errors", "ErrP µV", "jitter ms", "noise µV", "SNR dB"):
            table.add_column(column, justify="right")
        for t in truths:
            table.add_row(t.subject, str(t.n_trials), str(t.n_error), f"{t.errp_amplitude_uv:.1f}", f"{t.latency_jitter_ms:.0f}", f"{t.background_uv:.1f}", f"{t.snr_db:.1f}")
        err.print(table)
    sys.stdout.write(f"{out_dir}\n")


@app.command()
def preprocess(
    raw_dir: Annotated[Path, typer.Argument(help="Directory of raw EEG recordings (searched recursively).")],
    spec: Annotated[Optional[Path], typer.Option(help="TOML dataset spec (reader, marker codes, channels); default: the built-in synthetic cohort's.")] = None,
    l_freq: Annotated[float, typer.Option(help="Band-pass low edge, in Hz.")] = PreprocessConfig.l_freq,
    h_freq: Annotated[float, typer.Option(help="Band-pass high edge, in Hz.")] = PreprocessConfig.h_freq,
    reference: Annotated[str, typer.Option(help="'average', or the reference channel name(s), comma-separated.")] = PreprocessConfig.reference,
    sfreq: Annotated[float, typer.Option(help="Sampling rate after polyphase resampling, in Hz.")] = PreprocessConfig.sfreq,
    tmin: Annotated[float, typer.Option(help="Epoch start after feedback onset, in s.")] = PreprocessConfig.tmin,
    tmax: Annotated[float, typer.Option(help="Epoch end after feedback onset (exclusive), in s.")] = PreprocessConfig.tmax,
    reject_uv: Annotated[Optional[float], typer.Option(help="Drop epochs whose peak-to-peak amplitude exceeds this, in µV; default: keep all.")] = PreprocessConfig.reject_uv,
    store: StoreOption = DEFAULT_ROOT,
    quiet: QuietOption = False,
) -> None:
    """Filter, re-reference, resample and epoch raw EEG into an EpochSet artefact (HDF5)."""
    from rlihf_cli.eeg import preprocess as stage
    from rlihf_cli.eeg.spec import SYNTHETIC_SPEC, load_spec

    config = PreprocessConfig(
        l_freq=l_freq, h_freq=h_freq, reference=reference, sfreq=sfreq, tmin=tmin, tmax=tmax, reject_uv=reject_uv,
        spec=load_spec(spec) if spec else SYNTHETIC_SPEC,
    )
    with _progress(quiet, "subjects") as progress:
        epochs = stage.run(config, raw_dir, Store(store), progress)
    if not quiet:
        table = Table(title=f"epoch set {epochs.key[:12]}" + (" (reused)" if epochs.reused else ""))
        for column in ("subject", "epochs", "error", "correct", "error %", "rejected"):
            table.add_column(column, justify="right")
        for row in epochs.summary["per_subject"]:
            n = row["error"] + row["correct"]
            table.add_row(row["subject"], str(n), str(row["error"]), str(row["correct"]), f"{100 * row['error'] / n:.0f}", str(row["rejected"]))
        err.print(table)
    _emit_key(epochs.key)


@app.command("pretrain-decoder")
def pretrain_decoder(
    epochs: Annotated[Optional[str], typer.Option("--epochs", help="EpochSet key or prefix; default: the newest epoch set.")] = None,
    subjects: Annotated[Optional[str], typer.Option(help="Held-out subjects to run folds for, comma-separated (e.g. 1,2,3); default: all.")] = None,
    f1: Annotated[int, typer.Option("--f1", help="EEGNet temporal filters (F1).")] = DecoderConfig.F1,
    d: Annotated[int, typer.Option("--d", help="EEGNet spatial filters per temporal filter (D).")] = DecoderConfig.D,
    f2: Annotated[int, typer.Option("--f2", help="EEGNet separable-convolution filters (F2).")] = DecoderConfig.F2,
    kernel_length: Annotated[Optional[int], typer.Option(help="Temporal kernel, in samples; default: half the sampling rate.")] = DecoderConfig.kernel_length,
    dropout: Annotated[float, typer.Option(help="Dropout rate.")] = DecoderConfig.dropout,
    max_epochs: Annotated[int, typer.Option(help="Training epochs per fold, at most.")] = DecoderConfig.max_epochs,
    patience: Annotated[int, typer.Option(help="Early stopping: epochs without a lower validation loss.")] = DecoderConfig.patience,
    batch_size: Annotated[int, typer.Option(help="Mini-batch size, in epochs of EEG.")] = DecoderConfig.batch_size,
    lr: Annotated[float, typer.Option(help="Adam learning rate.")] = DecoderConfig.lr,
    val_fraction: Annotated[float, typer.Option(help="Share of the training subjects' epochs used for early stopping.")] = DecoderConfig.val_fraction,
    seed: Annotated[int, typer.Option(help="Seed of weights, batches and the validation split.")] = DecoderConfig.seed,
    threads: Annotated[int, typer.Option(help="torch threads in all, split between parallel folds.")] = 2,
    folds_parallel: Annotated[int, typer.Option(help="Folds trained at once, in separate processes, each with threads / folds-parallel torch threads.")] = 2,
    store: StoreOption = DEFAULT_ROOT,
    quiet: QuietOption = False,
) -> None:
    """Train EEGNet error decoders leave-one-subject-out (with an LDA baseline) -> Decoder artefact."""
    from rlihf_cli.artefacts import EpochSet
    from rlihf_cli.eeg import decoder as stage

    s = Store(store)
    epoch_set = EpochSet.resolve(s, epochs)
    if not epochs and not quiet:
        err.print(f"using epoch set {epoch_set.key[:12]} (the newest; pass --epochs KEY for another)")
    config = DecoderConfig(
        F1=f1, D=d, F2=f2, kernel_length=kernel_length, dropout=dropout, max_epochs=max_epochs, patience=patience,
        batch_size=batch_size, lr=lr, val_fraction=val_fraction, seed=seed,
        subjects=tuple(x.strip() for x in subjects.split(",") if x.strip()) if subjects else None,
    )
    with _progress(quiet, "epochs") as progress:
        decoder = stage.run(config, epoch_set, s, threads=threads, folds_parallel=folds_parallel, progress=progress)
    if not quiet:
        rows = decoder.metrics()
        table = Table(title=f"decoder {decoder.key[:12]}" + (" (reused)" if decoder.reused else "") + ": held-out subject accuracy")
        for column in ("subject", "pretrain acc", "held-out acc", "balanced acc", "AUC", "LDA bal. acc", "epochs"):
            table.add_column(column, justify="right")
        for row in (r for r in rows if r["model"] == "eegnet"):
            lda = next(r for r in rows if r["model"] == "lda" and r["subject"] == row["subject"])
            table.add_row(row["subject"], f"{row['pretrain_accuracy']:.3f}", f"{row['accuracy']:.3f}", f"{row['balanced_accuracy']:.3f}",
                          f"{row['auc']:.3f}", f"{lda['balanced_accuracy']:.3f}", str(row["epochs_trained"]))
        err.print(table)
    _emit_key(decoder.key)


# -- the robot task ---------------------------------------------------------------------------


@app.command()
def rollout(
    policy: Annotated[str, typer.Option(help="Reference policy: expert (the scripted path follower) or random (uniform actions).")] = "expert",
    episodes: Annotated[int, typer.Option(help="Episodes to run, seeded seed, seed+1, ...")] = 3,
    seed: Annotated[int, typer.Option(help="Seed of the first episode (the can's start offset, random actions).")] = 0,
    action: Annotated[str, typer.Option(help="Arm control: position (OSC_POSITION, 4-dim action) or pose (OSC_POSE, 7-dim).")] = SceneConfig.action,
    horizon: Annotated[int, typer.Option(help="Control steps per episode at 20 Hz.")] = SceneConfig.horizon,
    as_json: Annotated[bool, typer.Option("--json", help="Also print one JSON object per episode to stdout.")] = False,
    quiet: QuietOption = False,
) -> None:
    """Roll out the scripted expert or random actions in the pick-and-place scene and print the thesis's metrics."""
    from rlihf_cli.sim.rollout import POLICIES, roll_out_policy
    from rlihf_cli.sim.scene import ACTION_MODES
    from rlihf_cli.sim.env import TaskConfig

    if policy not in POLICIES:
        raise BadInput(f"--policy must be one of {', '.join(POLICIES)}, not {policy!r}.")
    if action not in ACTION_MODES:
        raise BadInput(f"--action must be one of {', '.join(ACTION_MODES)}, not {action!r}.")
    if episodes < 1 or horizon < 1:
        raise BadInput(f"--episodes and --horizon must be at least 1 (got {episodes} and {horizon}).")
    config = TaskConfig(scene=SceneConfig(action=action, horizon=horizon))
    with _progress(quiet, "steps") as progress:
        results = [e.summary() for e in roll_out_policy(policy, list(range(seed, seed + episodes)), config, progress=progress)]
    if not quiet:
        columns = {  # field: (header, format)
            "seed": ("seed", "{}"), "steps": ("steps", "{:.0f}"), "success": ("succ.", "{:.2f}"),
            "path_efficiency": ("eff.", "{:.3f}"), "path_deviation": ("dev. m", "{:.4f}"),
            "collisions": ("coll.", "{:.0f}"), "min_clearance": ("clear. m", "{:.3f}"),
            "error_fraction": ("errors", "{:.3f}"), "return_unified": ("return", "{:.2f}"),
        }
        table = Table(title=f"{policy}, {action} control, horizon {horizon}", caption=(
            "eff. = ideal / executed path length; dev. = RMS distance to the ideal path; coll. = steps in contact; "
            "clear. = minimum clearance; errors = share of steps the observer labels error; return = unified reward"))
        for header, _ in columns.values():
            table.add_column(header, justify="right")
        for row in results:
            table.add_row(*(fmt.format(float(row[c]) if c != "seed" else row[c]) for c, (_, fmt) in columns.items()))
        means = [fmt.format(sum(float(r[c]) for r in results) / len(results)) for c, (_, fmt) in columns.items() if c != "seed"]
        table.add_row("mean", *means, style="bold")
        err.print(table)
    if as_json:
        for row in results:
            sys.stdout.write(json.dumps(row) + "\n")


@app.command()
def train(
    reward: Annotated[str, typer.Option(help="Training reward: sparse, dense or rlihf (sparse + w_hf * (1 - p_error) from the EEG decoder).")] = "rlihf",
    subject: Annotated[Optional[str], typer.Option(help="Whose EEG gives the feedback (rlihf only), e.g. 5.")] = None,
    seed: Annotated[int, typer.Option(help="Seed of SAC, the environment and the epoch draws.")] = TrainConfig.seed,
    steps: Annotated[int, typer.Option(help="Training steps (control steps at 20 Hz).")] = TrainConfig.steps,
    eval_every: Annotated[int, typer.Option(help="Checkpoint interval in steps; `rlihf evaluate` rolls every checkpoint out.")] = TrainConfig.eval_every,
    w_hf: Annotated[float, typer.Option(help="Weight of the human feedback in [0, 10] (rlihf); start weight of a linear schedule.")] = TrainConfig.w_hf,
    w_hf_schedule: Annotated[str, typer.Option(help="constant, or linear from --w-hf to --w-hf-end over the run.")] = TrainConfig.w_hf_schedule,
    w_hf_end: Annotated[Optional[float], typer.Option(help="Final weight of the linear schedule.")] = TrainConfig.w_hf_end,
    decoder: Annotated[Optional[str], typer.Option("--decoder", help="Decoder key or prefix; default: the newest decoder.")] = None,
    epochs: Annotated[Optional[str], typer.Option("--epochs", help="EpochSet key or prefix whose epochs are replayed; default: the decoder's own.")] = None,
    feedback: Annotated[str, typer.Option(help="streaming (ring buffer and decoder every step), lookup (precomputed; identical rewards) or lsl (live EEG over Lab Streaming Layer).")] = "streaming",
    eeg_stream: Annotated[Optional[str], typer.Option(help="--feedback lsl: name of the LSL EEG stream (the amplifier's app, or rlihf play-eeg).")] = None,
    marker_stream: Annotated[str, typer.Option(help="--feedback lsl: name of the marker stream the trainer publishes.")] = "rlihf-events",
    feedback_interval: Annotated[float, typer.Option(help="--feedback lsl: seconds of robot motion per feedback event (one EEG epoch, one decoded reward).")] = 2.0,
    stream_timeout: Annotated[float, typer.Option(help="--feedback lsl: seconds to wait for the EEG stream; a stream silent this long stops the run.")] = 10.0,
    action: Annotated[str, typer.Option(help="Arm control: position (4-dim action) or pose (7-dim).")] = SceneConfig.action,
    horizon: Annotated[int, typer.Option(help="Control steps per episode.")] = SceneConfig.horizon,
    shaping: Annotated[Optional[list[str]], typer.Option("--shaping", help="Dense shaping setting NAME=VALUE, repeatable (dense only), e.g. reach_weight=0.1; see README.")] = None,
    lr: Annotated[float, typer.Option(help="SAC learning rate (SB3 default).")] = SACSettings.learning_rate,
    buffer_size: Annotated[Optional[int], typer.Option(help="Replay buffer size in transitions; default: --steps (SB3's 1e6 never fills sooner).")] = SACSettings.buffer_size,
    batch_size: Annotated[int, typer.Option(help="SAC batch size (SB3 default).")] = SACSettings.batch_size,
    tau: Annotated[float, typer.Option(help="Target network Polyak coefficient (SB3 default).")] = SACSettings.tau,
    gamma: Annotated[float, typer.Option(help="Discount factor (SB3 default).")] = SACSettings.gamma,
    learning_starts: Annotated[int, typer.Option(help="Random-action steps before learning (SB3 default).")] = SACSettings.learning_starts,
    train_freq: Annotated[int, typer.Option(help="Environment steps between gradient phases (SB3 default).")] = SACSettings.train_freq,
    gradient_steps: Annotated[int, typer.Option(help="Gradient steps per phase (SB3 default).")] = SACSettings.gradient_steps,
    ent_coef: Annotated[str, typer.Option(help="Entropy coefficient: auto, auto_<start> or a number (SB3 default auto).")] = SACSettings.ent_coef,
    net_arch: Annotated[str, typer.Option(help="Hidden layer sizes of actor and critics, comma-separated.")] = ",".join(map(str, SACSettings.net_arch)),
    demos: Annotated[int, typer.Option(help="Scripted-expert episodes put into the replay buffer before learning (0: SAC alone).")] = SACSettings.demos,
    expert_starts: Annotated[float, typer.Option(help="Share of training episodes in [0, 1] that start part-way along the scripted expert's way (0: all from the start pose).")] = SACSettings.expert_starts,
    threads: Annotated[int, typer.Option(help="torch threads of this run (the results are exact for a given number of threads).")] = 1,
    device: Annotated[str, typer.Option(help="Where SAC trains: auto (a GPU if torch sees one), cpu or cuda.")] = "auto",
    tensorboard: Annotated[Optional[Path], typer.Option(help="Also write TensorBoard logs here (needs the tensorboard package).")] = None,
    store: StoreOption = DEFAULT_ROOT,
    quiet: QuietOption = False,
) -> None:
    """Train a SAC policy in the pick-and-place scene -> Policy artefact (resumes an interrupted run)."""
    from rlihf_cli.artefacts import Decoder, EpochSet
    from rlihf_cli.rl import train as stage
    from rlihf_cli.sim.env import TaskConfig
    from rlihf_cli.sim.rewards import RewardConfig, with_shaping
    from rlihf_cli.sim.scene import ACTION_MODES

    if feedback != "lsl" and (eeg_stream or marker_stream != "rlihf-events"):
        raise BadInput("--eeg-stream and --marker-stream name the live EEG streams and need --feedback lsl.")
    if shaping and reward != "dense":
        raise BadInput(f"--shaping sets the dense reward's shaping and does not apply to --reward {reward}.")
    try:
        rewards = with_shaping(RewardConfig(), shaping or [])
    except ValueError as error:
        raise BadInput(str(error)) from None
    if action not in ACTION_MODES:
        raise BadInput(f"--action must be one of {', '.join(ACTION_MODES)}, not {action!r}.")
    try:
        layers = tuple(int(x) for x in net_arch.split(","))
    except ValueError:
        raise BadInput(f"--net-arch must be comma-separated layer sizes such as 256,256, not {net_arch!r}.") from None
    if horizon < 1 or any(n < 1 for n in layers):
        raise BadInput(f"--horizon ({horizon}) and every --net-arch layer must be at least 1.")
    sac = SACSettings(
        learning_rate=lr, buffer_size=buffer_size, batch_size=batch_size, tau=tau, gamma=gamma, learning_starts=learning_starts,
        train_freq=train_freq, gradient_steps=gradient_steps, ent_coef=ent_coef, net_arch=layers, demos=demos,
        expert_starts=expert_starts,
    )
    config = TrainConfig(
        reward=reward, subject=subject, seed=seed, steps=steps, eval_every=eval_every, w_hf=w_hf, w_hf_schedule=w_hf_schedule,
        w_hf_end=w_hf_end, sac=sac, task=TaskConfig(scene=SceneConfig(action=action, horizon=horizon), rewards=rewards),
    )
    config.check()
    live = None
    if feedback == "lsl":
        from rlihf_cli.live.feedback import LiveSettings
        from rlihf_cli.live.lslconfig import configure

        if reward != "rlihf":
            raise BadInput(f"--feedback lsl gives the rlihf reward its EEG; it does not apply to --reward {reward}.")
        live = LiveSettings(eeg_stream, marker_stream, feedback_interval, stream_timeout)
        live.check()
        lsl_config = configure()
        if not lsl_config.loopback and not quiet:
            err.print(f"LSL runs under {lsl_config.path} (LSLAPICFG), not rlihf's loopback-only config", markup=False, highlight=False)
    s = Store(store)
    decoder_artefact = epoch_set = None
    if reward == "rlihf":
        decoder_artefact = Decoder.resolve(s, decoder)
        epoch_set = EpochSet.resolve(s, epochs or decoder_artefact.manifest["inputs"]["epochs"])
        if not quiet and not decoder:
            err.print(f"using decoder {decoder_artefact.key[:12]} (the newest; pass --decoder KEY for another) and its epoch set {epoch_set.key[:12]}")
    with _progress(quiet, "steps") as progress:
        policy = stage.run(config, s, epoch_set, decoder_artefact, threads=threads, device=device, feedback_mode=feedback, live=live,
                           tensorboard=tensorboard, progress=progress)
    if not quiet:
        summary = policy.summary
        table = Table(title=f"policy {policy.key[:12]}" + (" (reused)" if policy.reused else ""))
        table.add_column("field")
        table.add_column("value", justify="right")
        for name in ("reward", "subject", "seed", "steps", "episodes", "checkpoints", "last_10_success_rate", "steps_per_s", "online_accuracy"):
            table.add_row(name.replace("_", " "), str(summary.get(name)))
        err.print(table)
    _emit_key(policy.key)


@app.command("play-eeg")
def play_eeg(
    epochs: Annotated[Optional[str], typer.Option("--epochs", help="EpochSet key or prefix whose epochs the subject plays; default: the newest epoch set.")] = None,
    subject: Annotated[str, typer.Option(help="Whose recorded epochs are played, e.g. 5.")] = ...,
    stream_name: Annotated[str, typer.Option(help="Name of the LSL EEG stream to publish.")] = "rlihf-eeg",
    marker_stream: Annotated[str, typer.Option(help="Name of the trainer's marker stream to listen to.")] = "rlihf-events",
    sfreq: Annotated[Optional[float], typer.Option(help="Stream sampling rate in Hz (epochs are resampled to it); default: the epoch set's.")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the epoch draws and the synthetic background.")] = 0,
    duration: Annotated[Optional[float], typer.Option(help="Stop after this many seconds; default: run until Ctrl-C.")] = None,
    drop_channel: Annotated[Optional[list[str]], typer.Option("--drop-channel", help="Leave this channel out of the stream, repeatable (to try a montage that lacks it).")] = None,
    log: Annotated[Optional[Path], typer.Option(help="Append one JSON line per marker (the epoch played, when) to this file.")] = None,
    record: Annotated[Optional[Path], typer.Option(help="Save every sample streamed (µV) with its timestamp to this .npz file on exit.")] = None,
    store: StoreOption = DEFAULT_ROOT,
    quiet: QuietOption = False,
) -> None:
    """A simulated subject: stream EEG over LSL and answer each trainer marker with a recorded epoch of its class."""
    from rlihf_cli.artefacts import EpochSet
    from rlihf_cli.live.lslconfig import configure
    from rlihf_cli.live.player import PlayerConfig, play

    if duration is not None and duration <= 0:
        raise BadInput(f"--duration must be a positive number of seconds, not {duration:g}.")
    lsl_config = configure()
    epoch_set = EpochSet.resolve(Store(store), epochs)
    say = (lambda text: None) if quiet else (lambda text: err.print(text, markup=False, highlight=False))
    if not lsl_config.loopback:
        say(f"LSL runs under {lsl_config.path} (LSLAPICFG), not rlihf's loopback-only config")
    config = PlayerConfig(stream_name=stream_name, marker_stream=marker_stream, sfreq=sfreq, seed=seed, duration_s=duration,
                          drop_channels=tuple(drop_channel or ()), log=log, record=record)
    stats = play(epoch_set, subject, config, note=say)
    say(f"played {stats.played[1]} error and {stats.played[0]} correct epochs for {stats.markers} markers "
        f"({stats.late} late, {stats.unlabelled} without a label), {stats.samples} samples")


@app.command()
def evaluate(
    policy: Annotated[Optional[list[str]], typer.Option("--policy", help="Policy key or prefix, or expert / random; repeatable. Default: every policy in the store.")] = None,
    task_of: Annotated[Optional[str], typer.Option("--task-of", help="Policy key or prefix whose task the expert and random references are evaluated in; default: the task the named policies, else every policy in the store, share.")] = None,
    rollouts: Annotated[int, typer.Option(help="Rollouts per checkpoint (deterministic policy).")] = EvaluationConfig.rollouts,
    seed_base: Annotated[int, typer.Option(help="Rollout i starts from seed seed_base + i, apart from training seeds.")] = EvaluationConfig.seed_base,
    jobs: Annotated[int, typer.Option(help="Worker processes rolling out a policy's checkpoints at once (the results do not depend on it).")] = 1,
    store: StoreOption = DEFAULT_ROOT,
    quiet: QuietOption = False,
) -> None:
    """Roll out every checkpoint of each policy under the unified reward -> one Evaluation artefact per policy."""
    from rlihf_cli.artefacts import Policy
    from rlihf_cli.rl import evaluate as stage

    s = Store(store)
    config = EvaluationConfig(rollouts=rollouts, seed_base=seed_base)
    config.check()
    if jobs < 1:
        raise BadInput(f"--jobs must be at least 1, not {jobs}.")
    names = policy or [m["key"] for m in s.manifests(Policy.kind)]
    if not names:
        raise BadInput(f"store '{s.root}' has no policy artefacts; run `rlihf train` first or pass --policy expert.")
    targets = [n if n in stage.REFERENCE_POLICIES else Policy.resolve(s, n) for n in names]  # resolve all before any work
    trained = [t for t in targets if not isinstance(t, str)]
    task = None
    if task_of and len(trained) == len(targets):
        raise BadInput("--task-of names the task of the expert and random references; pass --policy expert or --policy random with it.")
    if len(trained) < len(targets):  # the references: in the named policy's task, else in the one the policies share
        if task_of:
            beside = [Policy.resolve(s, task_of)]
        else:
            beside = trained or [Policy.load(s.directory_of(m)) for m in s.manifests(Policy.kind)]
        task = stage.reference_task(beside)
        if not quiet and beside:
            err.print(f"references in the task of policy {beside[0].key[:8]}" + (f" (and {len(beside) - 1} more)" if len(beside) > 1 else "")
                      + f": {task.scene.action} control, horizon {task.scene.horizon}")
    evaluations = []
    with _progress(quiet, "steps") as progress:
        for target in targets:
            if isinstance(target, str):
                evaluations.append(stage.evaluate_reference(target, s, config, task, progress=progress))
            else:
                evaluations.append(stage.evaluate_policy(target, s, config, progress=progress, jobs=jobs))
    if not quiet:
        table = Table(title=f"evaluations ({rollouts} rollouts per checkpoint, unified reward)")
        for column in ("evaluation", "policy", "reward", "subj.", "seed", "ckpts", "success", "return"):
            table.add_column(column, justify="right")
        table.caption = "success and return (mean ± std) at the last checkpoint; * = reused from the store"
        for e in evaluations:
            last = e.summary["curve"][-1]
            table.add_row(e.key[:8] + ("*" if e.reused else ""), str(e.summary["policy"])[:8], str(e.summary["reward"]),
                          str(e.summary.get("subject") or "-"), str(e.summary.get("seed", "-")), str(e.summary["checkpoints"]),
                          f"{last['success_rate']:.2f}", f"{last['return_mean']:.2f} ± {last['return_std']:.2f}")
        err.print(table)
    for e in evaluations:
        _emit_key(e.key)


@app.command()
def report(
    evaluations: Annotated[Optional[list[str]], typer.Option("--evaluations", help="Evaluation keys or prefixes, repeatable; default: every evaluation in the store.")] = None,
    out: Annotated[Path, typer.Option(help="Directory that receives a copy of the report.")] = Path("report"),
    store: StoreOption = DEFAULT_ROOT,
    quiet: QuietOption = False,
) -> None:
    """Phase table, statistics and figures from the evaluations -> Report artefact (also copied to --out)."""
    from rlihf_cli.report import build as stage

    s = Store(store)
    result = stage.run(s, evaluations, out)
    if not quiet:
        summary = result.summary
        err.print(f"report {result.key[:12]}" + (" (reused)" if result.reused else "") +
                  f": {summary['runs']} runs, {summary['references']} references; conditions {', '.join(summary['conditions'])}"
                  + (f"; missing {', '.join(summary['missing'])}" if summary["missing"] else "")
                  + (f"; left out {len(summary['left_out'])} reference evaluation(s) in other tasks" if summary.get("left_out") else "")
                  + f" -> {out / 'report.html'}",
                  markup=False, highlight=False, soft_wrap=True)
    _emit_key(result.key)


# -- the whole protocol -----------------------------------------------------------------------


@app.command()
def sweep(
    preset: Annotated[Optional[str], typer.Option(help="Built-in protocol: thesis (the full protocol), lite (3 subjects x 3 seeds x 4 conditions, full budget) or smoke (a tiny check).")] = None,
    protocol: Annotated[Optional[Path], typer.Option(help="Protocol TOML file (see README: decoder, conditions, subjects, seeds, budget, expert help, evaluation).")] = None,
    epochs: Annotated[Optional[str], typer.Option("--epochs", help="EpochSet key or prefix the protocol runs on; default: the newest epoch set.")] = None,
    address: Annotated[Optional[str], typer.Option(help="Ray cluster: auto, HOST:PORT or ray://HOST:PORT; default (and no RAY_ADDRESS): an embedded Ray on this machine, on 127.0.0.1 only.")] = None,
    cpus_per_run: Annotated[int, typer.Option(help="CPUs per Ray task, and torch threads per run.")] = 1,
    gpus_per_run: Annotated[float, typer.Option(help="GPUs per training run (a share such as 0.5 is allowed); 0: train on the CPU.")] = 0.0,
    max_parallel: Annotated[Optional[int], typer.Option(help="Tasks running at once, at most; default: as many as the CPUs allow.")] = None,
    dry_run: Annotated[bool, typer.Option(help="Only print the plan: every node, its key, cached or pending, and the CPU-hours pending.")] = False,
    out: Annotated[Optional[Path], typer.Option(help="Directory that receives a copy of the report; default: report/<protocol name>.")] = None,
    store: StoreOption = DEFAULT_ROOT,
    quiet: QuietOption = False,
) -> None:
    """Run a whole protocol (decoder, training runs, evaluations, report) as Ray tasks; print the report's key."""
    from rlihf_cli.artefacts import Report
    from rlihf_cli.sweep import cluster, live
    from rlihf_cli.sweep import protocol as protocols
    from rlihf_cli.sweep.engine import Engine
    from rlihf_cli.sweep.plan import make_plan, resolve_epochs

    if (preset is None) == (protocol is None):
        raise BadInput(f"give either --preset ({', '.join(protocols.PRESETS)}) or --protocol FILE.toml, not {'both' if preset else 'neither'}.")
    chosen = protocols.load_preset(preset) if preset else protocols.load_file(protocol)
    if cpus_per_run < 1:
        raise BadInput(f"--cpus-per-run must be at least 1, not {cpus_per_run}.")
    if gpus_per_run < 0:
        raise BadInput(f"--gpus-per-run must be 0 or more, not {gpus_per_run:g}.")
    if max_parallel is not None and max_parallel < 1:
        raise BadInput(f"--max-parallel must be at least 1, not {max_parallel}.")
    s = Store(store.resolve())
    epoch_set = resolve_epochs(s, epochs, chosen)
    plan = make_plan(chosen, s, epoch_set)
    wide = Console(stderr=True, width=None if err.is_terminal else 220)
    if dry_run:
        wide.print(live.plan_table(plan))
        if plan.unresolved:
            wide.print(f"note: {plan.unresolved}.", markup=False, highlight=False)
        return
    if not quiet:
        if epoch_set and not epochs:
            err.print(f"using epoch set {epoch_set.key[:12]} (the newest; pass --epochs KEY for another)")
        err.print(f"protocol {chosen.name}: {len(plan.nodes)} nodes, {len(plan.nodes) - len(plan.pending)} in the store, "
                  f"{len(plan.pending)} to run (about {plan.pending_cpu_hours:.2f} CPU-h)", markup=False, highlight=False)
        if plan.unresolved:
            err.print(f"note: {plan.unresolved}.", markup=False, highlight=False, soft_wrap=True)
    outcome = None
    if plan.pending:
        with cluster.connect(address, cpus_per_run, gpus_per_run) as ray_cluster:
            if not quiet:
                err.print(f"running on {ray_cluster.describe()}", markup=False, highlight=False)
            engine = Engine(s, lambda: make_plan(chosen, s, epoch_set, plan.rates), live.make_view(s, err, quiet),
                            cpus_per_run=cpus_per_run, gpus_per_run=gpus_per_run, max_parallel=max_parallel)
            outcome = engine.run(plan)
        plan = outcome.plan
        problems = [(i, outcome.errors[i]) for i in outcome.failed + outcome.skipped]
        if problems:
            for node_id, message in problems:
                err.print(f"{'failed' if node_id in outcome.failed else 'skipped'}: {node_id}: {message}", style="red", markup=False,
                          highlight=False, soft_wrap=True)
            err.print(f"{len(outcome.failed)} node(s) failed and {len(outcome.skipped)} could not run; the rest are in the store. "
                      "Run the same command again to retry only what is missing.", style="red", markup=False, highlight=False)
            raise typer.Exit(1)
    report_node = plan.report
    report = Report.load(s.artefact_dir(Report.kind, report_node.key))
    destination = out or Path("report") / chosen.name
    destination.mkdir(parents=True, exist_ok=True)
    for name in report.files():
        (destination / name).write_bytes((report.directory / name).read_bytes())
    if not quiet:
        err.print(f"report {report.key[:12]}" + (" (all nodes were in the store)" if outcome is None else "") + f" -> {destination / Report.HTML}",
                  markup=False, highlight=False, soft_wrap=True)
    _emit_key(report.key)


# -- the artefact store -----------------------------------------------------------------------


@app.command("ls")
def list_artefacts(
    kind: Annotated[Optional[str], typer.Argument(help="Only artefacts of this kind (epochs, decoder, policy, ...).")] = None,
    stale: Annotated[bool, typer.Option("--stale", help="Only artefacts made by other rlihf code or library versions than the installed ones, and how they differ.")] = False,
    store: StoreOption = DEFAULT_ROOT,
) -> None:
    """List the artefacts in the store, oldest first."""
    from rlihf_cli.provenance import differences

    s = Store(store)
    if kind and kind not in s.kinds():
        raise BadInput(f"store '{store}' has no artefacts of kind '{kind}'; it has: {', '.join(s.kinds()) or 'none'}.")
    manifests = s.manifests(kind)
    table = Table(title=f"{'stale ' if stale else ''}artefacts in {store}")
    for column in ("kind", "key", "created", "made by other" if stale else "summary"):
        table.add_column(column)
    shown = 0
    for m in manifests:
        if stale:
            found = differences(m)
            if not found:
                continue
            detail = "; ".join(found)
        else:
            detail = _summary_text(m["summary"])
        table.add_row(m["kind"], m["key"][:12], m["created_at"][:19].replace("T", " "), detail)
        shown += 1
    if shown:
        Console().print(table)
    elif stale and manifests:
        err.print(f"no stale artefacts in '{store}': the installed code and libraries made all {len(manifests)}.")
    else:
        err.print(f"store '{store}' holds no artefacts.")


@app.command()
def show(key: Annotated[str, typer.Argument(help="Artefact key or unique prefix.")], store: StoreOption = DEFAULT_ROOT) -> None:
    """Print an artefact's manifest (JSON) to stdout."""
    sys.stdout.write(json.dumps(Store(store).find(key), indent=2, sort_keys=True) + "\n")


@app.command()
def verify(key: Annotated[Optional[str], typer.Argument(help="Artefact key or prefix; default: every artefact.")] = None, store: StoreOption = DEFAULT_ROOT) -> None:
    """Re-derive each key from its manifest and re-hash payload files; exit 1 naming each problem."""
    s = Store(store, warn=False)
    manifests = s.manifests()  # also notes the artefact directories whose manifest is unreadable or missing
    prefix = (key or "").strip().lower()
    unreadable = {path: why for path, why in s.unreadable.items() if path.relative_to(s.root).parts[1].startswith(prefix)}
    if key is not None:
        readable = [m for m in manifests if m["key"].startswith(prefix)]
        manifests = [s.find(key)] if readable or not unreadable else []
    damaged = len(unreadable)
    for path, why in unreadable.items():
        err.print(f"damaged: {path}: {why}", markup=False, highlight=False, soft_wrap=True)
    for m in manifests:
        problems = s.verify(m)
        damaged += bool(problems)
        for problem in problems:
            err.print(f"damaged: {problem}", markup=False, highlight=False, soft_wrap=True)
    total = len(manifests) + len(unreadable)
    err.print(f"verified {total} artefact(s): {total - damaged} intact, {damaged} damaged.")
    if damaged:
        raise typer.Exit(1)


@app.command()
def gc(
    keep_latest: Annotated[Optional[int], typer.Option(help="Keep only the N newest artefacts of each kind (and the inputs of every kept one).")] = None,
    kind: Annotated[Optional[str], typer.Option(help="With --keep-latest: only this kind.")] = None,
    work: Annotated[bool, typer.Option(help="Also remove unfinished, resumable work (not that of a run in progress).")] = False,
    dry_run: Annotated[bool, typer.Option(help="Only list what would be removed.")] = False,
    store: StoreOption = DEFAULT_ROOT,
) -> None:
    """Remove staging debris of crashed writers and, if asked, old artefacts; what another process is using is skipped."""
    if keep_latest is not None and keep_latest < 0:
        raise BadInput(f"--keep-latest {keep_latest} must be zero or more.")
    if kind and keep_latest is None:
        raise BadInput("--kind only applies together with --keep-latest N.")
    done = Store(store).gc(keep_latest=keep_latest, kind=kind, work=work, dry_run=dry_run)
    for path in done.skipped:
        err.print(f"skipped {path}: in use by another process", markup=False, highlight=False, soft_wrap=True)
    for path in done.removed:
        err.print(("would remove " if dry_run else "removed ") + str(path), markup=False, highlight=False, soft_wrap=True)
    if done.leftover:
        err.print(f"emptied {len(done.leftover)} item(s) an interrupted gc or write left in the trash.", markup=False, highlight=False)
    err.print(f"{'would remove' if dry_run else 'removed'} {len(done.removed)} item(s), skipped {len(done.skipped)} in use.")


def main() -> None:
    """Entry point: bad input -> one sentence and exit 2."""
    os.environ.setdefault("MNE_LOGGING_LEVEL", "WARNING")
    try:
        app()
    except BadInput as exc:
        err.print(f"error: {exc}", style="red", markup=False, highlight=False, soft_wrap=True)
        raise SystemExit(2) from None
    except KeyboardInterrupt:
        err.print("interrupted: finished work is kept; run the same command again to resume.", style="yellow", markup=False, highlight=False)
        raise SystemExit(130) from None
