"""The built-in synthetic ErrP cohort: realistic actiChamp-like recordings with known ground truth.

Each subject watches a robot; at each feedback onset the robot's action is correct or
an error. The EEG is the sum of a spatially correlated 1/f background, posterior alpha,
eye blinks, 50 Hz line noise and slow electrode drift, a visual evoked response to every
feedback event and, on error trials only, an error-related potential at fronto-central
sites (Ne near 250 ms, Pe near 300-450 ms, a late negativity) with per-trial latency and
amplitude jitter. Subjects differ in ErrP amplitude, latency, jitter and noise, so a
decoder trained on the others transfers to each subject to a different degree.

Subject ``k`` depends only on ``(seed, k)``: asking for fewer subjects gives the same
first ones, and the same seed gives identical bytes.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Callable

import numpy as np

from rlihf_cli.eeg.brainvision import Marker, stimulus_code, write_brainvision
from rlihf_cli.eeg.montage import ACTICHAMP_32, positions, standard_positions
from rlihf_cli.durable import replace_atomically

GENERATOR_VERSION = 1
TRIAL_START_CODE = 1
CORRECT_CODE = 10
ERROR_CODE = 20
GROUND_TRUTH_FILE = "ground_truth.json"
QUALITY_SLOTS = 12  # subject qualities are stratified over this many slots


@dataclass(frozen=True)
class SynthConfig:
    """Options of ``rlihf synth-eeg``."""

    subjects: int = 12  # number of subjects (recordings)
    minutes: float = 20.0  # recording length per subject, minutes
    seed: int = 0  # cohort seed: same seed, same bytes
    sfreq: float = 1000.0  # amplifier sampling rate, Hz


@dataclass
class SubjectTruth:
    """What the generator put into one recording (written to ground_truth.json)."""

    subject: str
    quality: float  # latent decodability in [0, 1]
    errp_amplitude_uv: float  # Pe peak amplitude at FCz
    latency_shift_ms: float  # subject's ErrP latency offset
    latency_jitter_ms: float  # trial-to-trial latency s.d.
    amplitude_variability: float  # trial-to-trial log-amplitude s.d.
    background_uv: float  # broadband background s.d. per channel
    aperiodic_exponent: float  # 1/f^exponent power spectrum
    alpha_hz: float
    alpha_uv: float
    blink_rate_hz: float
    blink_uv: float
    line_noise_uv: float
    drift_uv: float
    error_ratio: float
    n_trials: int = 0
    n_error: int = 0
    snr_db: float = 0.0  # mean ErrP RMS (150-650 ms) over 1-20 Hz background s.d., at FCz


def subject_label(index: int) -> str:
    return f"{index + 1:02d}"


def draw_subject(seed: int, index: int) -> tuple[SubjectTruth, np.random.Generator]:
    """The subject's parameters and the generator for its signals."""
    rng = np.random.default_rng([seed, index])
    slot = (index * 7) % QUALITY_SLOTS  # 7 is coprime with 12: the first 12 subjects cover every slot
    quality = float((slot + rng.uniform(0.1, 0.9)) / QUALITY_SLOTS)
    truth = SubjectTruth(
        subject=subject_label(index),
        quality=quality,
        errp_amplitude_uv=float(6.0 + 10.0 * quality),
        latency_shift_ms=float(np.clip(rng.normal(0.0, 25.0), -50.0, 50.0)),
        latency_jitter_ms=float(55.0 - 30.0 * quality),
        amplitude_variability=float(rng.uniform(0.25, 0.45)),
        background_uv=float((11.0 - 3.0 * quality) * rng.uniform(0.9, 1.1)),
        aperiodic_exponent=float(rng.uniform(1.0, 1.6)),
        alpha_hz=float(rng.uniform(8.5, 11.5)),
        alpha_uv=float(rng.uniform(4.0, 12.0)),
        blink_rate_hz=float(rng.uniform(0.15, 0.4)),
        blink_uv=float(rng.uniform(80.0, 180.0)),
        line_noise_uv=float(rng.uniform(1.0, 6.0)),
        drift_uv=float(rng.uniform(10.0, 40.0)),
        error_ratio=float(rng.uniform(0.2, 0.3)),
    )
    return truth, rng


# -- signal components ------------------------------------------------------------------------

def _shaped_noise(rng: np.random.Generator, shape: tuple[int, int], sfreq: float, gain: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """White noise filtered in the frequency domain by ``gain(freqs)``, rows scaled to unit s.d."""
    spectrum = np.fft.rfft(rng.standard_normal(shape), axis=-1)
    spectrum *= gain(np.fft.rfftfreq(shape[-1], 1.0 / sfreq))
    signal = np.fft.irfft(spectrum, n=shape[-1], axis=-1)
    signal /= signal.std(axis=-1, keepdims=True)
    return signal


def _gaussian_topography(xyz: np.ndarray, centre: str, width_m: float) -> np.ndarray:
    d = np.linalg.norm(xyz - standard_positions()[centre], axis=1)
    return np.exp(-0.5 * (d / width_m) ** 2)


def _spatial_mixing(xyz: np.ndarray, width_m: float = 0.045) -> np.ndarray:
    """Volume conduction: each channel sees nearby sources; rows have unit norm."""
    d = np.linalg.norm(xyz[:, None, :] - xyz[None, :, :], axis=-1)
    mix = np.exp(-0.5 * (d / width_m) ** 2)
    return mix / np.linalg.norm(mix, axis=1, keepdims=True)


def _gauss(t: np.ndarray, centre_s: np.ndarray | float, width_s: float) -> np.ndarray:
    return np.exp(-0.5 * ((t - centre_s) / width_s) ** 2)


def errp_waveform(t: np.ndarray, amplitude_uv: float | np.ndarray, shift_s: float | np.ndarray) -> np.ndarray:
    """The ErrP at FCz: Ne (~250 ms), Pe (~370 ms) and a late negativity (~560 ms)."""
    return amplitude_uv * (
        -1.0 * _gauss(t, 0.250 + shift_s, 0.040)
        + 1.0 * _gauss(t, 0.370 + shift_s, 0.055)
        - 0.4 * _gauss(t, 0.560 + shift_s, 0.080)
    )


def _trial_schedule(rng: np.random.Generator, duration_s: float, error_ratio: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Trial-start times, feedback-onset times (s) and error labels for one recording."""
    starts, onsets = [], []
    t = 5.0  # rest before the first trial
    while True:
        onset = t + rng.uniform(1.0, 2.0)  # the robot moves, then the (erroneous or correct) action
        if onset + 3.0 > duration_s:
            break
        starts.append(t)
        onsets.append(onset)
        t = onset + rng.uniform(2.5, 3.5)
    n = len(onsets)
    labels = np.zeros(n, dtype=np.int8)
    n_error = int(round(error_ratio * n))
    labels[rng.choice(n, size=n_error, replace=False)] = 1
    return np.array(starts), np.array(onsets), labels


def simulate_subject(truth: SubjectTruth, rng: np.random.Generator, minutes: float, sfreq: float) -> tuple[np.ndarray, list[Marker]]:
    """One recording: ``[32, n_samples]`` microvolts (float32) and its markers. Fills truth's counts."""
    n = int(round(minutes * 60.0 * sfreq))
    if n < int(10 * sfreq):
        raise ValueError("a recording must last at least 10 s")
    xyz = positions(ACTICHAMP_32)
    n_ch = len(ACTICHAMP_32)
    fcz = ACTICHAMP_32.index("FCz")

    def aperiodic(f: np.ndarray) -> np.ndarray:
        g = (f**2 + 0.5**2) ** (-truth.aperiodic_exponent / 4.0)
        g[0] = 0.0
        return g

    data = _spatial_mixing(xyz) @ _shaped_noise(rng, (n_ch, n), sfreq, aperiodic)
    data *= truth.background_uv

    alpha = _shaped_noise(rng, (1, n), sfreq, lambda f: np.exp(-0.5 * ((f - truth.alpha_hz) / 0.8) ** 2))[0]
    envelope = np.exp(0.4 * _shaped_noise(rng, (1, n), sfreq, lambda f: (f < 0.2).astype(float))[0])
    alpha_topo = _gaussian_topography(xyz, "Oz", 0.06)
    data += truth.alpha_uv * np.outer(alpha_topo, alpha * envelope)

    # the background at FCz before artefacts, for the ground-truth SNR
    band = np.fft.rfft(data[fcz])
    freqs = np.fft.rfftfreq(n, 1.0 / sfreq)
    band[(freqs < 1.0) | (freqs > 20.0)] = 0.0
    background_sd = float(np.fft.irfft(band, n=n).std())

    # eye blinks: frontal, large, ~0.4 s
    to_eyes = np.linalg.norm(xyz - standard_positions()["Fpz"], axis=1)
    blink_topo = np.exp(-np.maximum(to_eyes - to_eyes.min(), 0.0) / 0.03)  # full size at Fp1/Fp2
    blink_t = np.arange(int(0.6 * sfreq)) / sfreq
    blink_shape = (blink_t / 0.1) * np.exp(1.0 - blink_t / 0.1)
    blink_times = np.cumsum(rng.exponential(1.0 / truth.blink_rate_hz, size=int(n / sfreq * truth.blink_rate_hz * 2) + 10))
    for bt in blink_times[blink_times < n / sfreq - 1.0]:
        i = int(bt * sfreq)
        data[:, i : i + blink_shape.size] += np.outer(blink_topo, truth.blink_uv * rng.uniform(0.7, 1.3) * blink_shape)

    # 50 Hz mains and its third harmonic, electrode-dependent
    t = np.arange(n) / sfreq
    line_amp = truth.line_noise_uv * rng.uniform(0.5, 1.5, size=n_ch)
    phase = rng.uniform(0, 2 * np.pi, size=n_ch)
    data += line_amp[:, None] * np.sin(2 * np.pi * 50.0 * t[None, :] + phase[:, None])
    data += 0.3 * line_amp[:, None] * np.sin(2 * np.pi * 150.0 * t[None, :] + 3 * phase[:, None])

    # slow electrode drift: a random walk sampled at 1 Hz, interpolated
    knots = np.arange(0.0, n / sfreq + 1.0)
    walk = np.cumsum(rng.standard_normal((n_ch, knots.size)), axis=1)
    walk -= walk.mean(axis=1, keepdims=True)
    walk /= walk.std(axis=1, keepdims=True) + 1e-12
    for ch in range(n_ch):
        data[ch] += truth.drift_uv * np.interp(t, knots, walk[ch])

    # events: a visual evoked response to every feedback, the ErrP on errors
    starts, onsets, labels = _trial_schedule(rng, n / sfreq, truth.error_ratio)
    window = np.arange(int(1.0 * sfreq)) / sfreq
    vep_topo = _gaussian_topography(xyz, "Oz", 0.05)
    p3_topo = _gaussian_topography(xyz, "Pz", 0.06)
    errp_topo = _gaussian_topography(xyz, "FCz", 0.055)
    vep = 3.0 * _gauss(window, 0.100, 0.02) - 4.0 * _gauss(window, 0.170, 0.03)
    p3 = 2.5 * _gauss(window, 0.380, 0.09)
    shift = truth.latency_shift_ms / 1000.0
    for onset, label in zip(onsets, labels):
        i = int(round(onset * sfreq))
        evoked = np.outer(vep_topo, vep) + np.outer(p3_topo, p3)
        if label:
            jitter = rng.normal(0.0, truth.latency_jitter_ms / 1000.0)
            amplitude = truth.errp_amplitude_uv * np.exp(rng.normal(0.0, truth.amplitude_variability))
            evoked += np.outer(errp_topo, errp_waveform(window, amplitude, shift + jitter))
        data[:, i : i + window.size] += evoked

    template = errp_waveform(window, truth.errp_amplitude_uv, shift)
    in_window = (window >= 0.15) & (window <= 0.65)
    truth.snr_db = float(20 * np.log10(np.sqrt(np.mean(template[in_window] ** 2)) / background_sd))
    truth.n_trials = int(labels.size)
    truth.n_error = int(labels.sum())

    markers = [Marker("Stimulus", stimulus_code(TRIAL_START_CODE), int(round(s * sfreq))) for s in starts]
    markers += [
        Marker("Stimulus", stimulus_code(ERROR_CODE if label else CORRECT_CODE), int(round(o * sfreq)))
        for o, label in zip(onsets, labels)
    ]
    return data.astype(np.float32), markers


def recording_paths(out_dir: Path, subject: str) -> list[Path]:
    return [Path(out_dir) / f"sub-{subject}{ext}" for ext in (".vhdr", ".vmrk", ".eeg")]


def _write_ground_truth(out_dir: Path, config: SynthConfig, truths: list[SubjectTruth]) -> None:
    """Record what is finished so far; rewritten (atomically) after every subject."""
    ground_truth = {
        "generator_version": GENERATOR_VERSION,
        "config": asdict(config),
        "complete": len(truths) == config.subjects,
        "channels": list(ACTICHAMP_32),
        "markers": {
            "trial_start": stimulus_code(TRIAL_START_CODE),
            "correct_feedback": stimulus_code(CORRECT_CODE),
            "error_feedback": stimulus_code(ERROR_CODE),
        },
        "subjects": [asdict(t) for t in truths],
    }
    with replace_atomically(out_dir / GROUND_TRUTH_FILE) as tmp:
        tmp.write_text(json.dumps(ground_truth, indent=2) + "\n")


def finished_subjects(out_dir: Path, config: SynthConfig) -> dict[str, SubjectTruth] | None:
    """Subjects already written by an earlier run with this config; None if the directory holds another cohort."""
    truth_path = Path(out_dir) / GROUND_TRUTH_FILE
    if not truth_path.is_file():
        return {}
    recorded = json.loads(truth_path.read_text())
    if recorded.get("config") != asdict(config) or recorded.get("generator_version") != GENERATOR_VERSION:
        return None
    return {
        s["subject"]: SubjectTruth(**s)
        for s in recorded["subjects"]
        if all(p.is_file() for p in recording_paths(out_dir, s["subject"]))
    }


def synthesise_cohort(out_dir: Path, config: SynthConfig, on_subject: Callable[[SubjectTruth], None] | None = None) -> list[SubjectTruth]:
    """Write ``sub-XX.vhdr/.vmrk/.eeg`` for each subject and ``ground_truth.json`` into ``out_dir``.

    Subjects finished by an interrupted run with the same config are kept, not redone.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    done = finished_subjects(out_dir, config)
    if done is None:
        raise ValueError(f"{out_dir} holds a cohort with other settings")
    truths: list[SubjectTruth] = []
    start_date = datetime(2024, 3, 4, 9, 0, tzinfo=timezone.utc) + timedelta(days=int(config.seed) % 1000)
    for index in range(config.subjects):
        label = subject_label(index)
        if label in done:
            truths.append(done[label])
        else:
            truth, rng = draw_subject(config.seed, index)
            data, markers = simulate_subject(truth, rng, config.minutes, config.sfreq)
            write_brainvision(
                out_dir / f"sub-{truth.subject}.vhdr",
                data,
                config.sfreq,
                ACTICHAMP_32,
                markers,
                positions_m=positions(ACTICHAMP_32),
                meas_date=start_date + timedelta(days=index),
                comment=f"rlihf synthetic ErrP cohort, generator v{GENERATOR_VERSION}, seed {config.seed}, subject {truth.subject}",
            )
            del data
            truths.append(truth)
            _write_ground_truth(out_dir, config, truths)
        if on_subject is not None:
            on_subject(truths[-1])
    _write_ground_truth(out_dir, config, truths)
    return truths
