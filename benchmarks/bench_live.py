"""Benchmark: a subject's held-out epochs through LSL against the same epochs decoded offline.

Starts ``rlihf play-eeg`` for the subject (by default at 1000 Hz, so that the trainer's side
filters, re-references and resamples to the decoder's 256 Hz as preprocess did), then,
through the trainer's own live feedback path (``live/feedback.py``), pushes one marker per
stored epoch, labelled with that epoch's class, ``--interval`` seconds apart. The player
draws epochs of each class without replacement, so every epoch of the subject is played
once; its log says which epoch answered which marker. Reports the decoder's accuracy on
the epochs through LSL and on the same epochs as stored (what ``--feedback lookup`` uses),
how often the two judgements agree, the latency from marker to decoded p(error) and the
time of the decode alone.

    .venv/bin/python benchmarks/bench_live.py --store DIR --subject 5 [--events N] [--interval 2.05] [--sfreq 1000]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "src"))

import result_files  # noqa: E402

from rlihf_cli.live.lslconfig import configure  # noqa: E402

configure()

from rlihf_cli.artefacts import Decoder, EpochSet  # noqa: E402
from rlihf_cli.eeg.metrics import classification_metrics  # noqa: E402
from rlihf_cli.live.feedback import LiveFeedback, LiveSettings  # noqa: E402
from rlihf_cli.live.online import Preprocessing  # noqa: E402
from rlihf_cli.store import Store  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", type=Path, required=True)
    parser.add_argument("--subject", default="5")
    parser.add_argument("--events", type=int, default=None, help="markers to push (default: one per stored epoch)")
    parser.add_argument("--interval", type=float, default=2.05, help="seconds between markers (>= the epoch window)")
    parser.add_argument("--sfreq", type=float, default=1000.0, help="the player's stream rate")
    args = parser.parse_args()

    import torch

    torch.set_num_threads(1)  # as a training run decodes (rlihf train --threads 1)
    store = Store(args.store)
    decoder = Decoder.resolve(store)
    epochs = EpochSet.resolve(store, decoder.manifest["inputs"]["epochs"])
    data = epochs.subject(args.subject)
    fold = decoder.fold(args.subject)
    name = f"bench-{uuid.uuid4().hex[:6]}"
    log = Path(tempfile.mkdtemp()) / "played.jsonl"
    player = subprocess.Popen([sys.executable, "-m", "rlihf_cli", "play-eeg", "--epochs", epochs.key, "--subject", args.subject,
                               "--sfreq", str(args.sfreq), "--stream-name", name, "--marker-stream", f"{name}-m", "--log", str(log),
                               "--store", str(args.store), "--quiet"], env={**os.environ, "PYTHONPATH": str(HERE.parent / "src")})
    feedback = LiveFeedback(LiveSettings(name, f"{name}-m", args.interval, 30.0), fold,
                            Preprocessing.of_epochs(epochs.attrs, "epoch set"), "bench")
    try:
        stream = feedback.connect()
        labels = data.y[: args.events] if args.events else data.y
        decoded = []
        start = time.perf_counter()
        for i, label in enumerate(labels):
            target = start + i * args.interval
            while time.perf_counter() < target:
                decoded += feedback.poll()
                time.sleep(0.002)
            feedback.push(i, i, 1, bool(label))
        decoded += feedback.wait()
    finally:
        feedback.close()
        player.terminate()
        player.wait()
    played = {p["event"]: p for p in map(json.loads, log.read_text().splitlines())}
    index = np.array([played[e.event]["epoch"] for e in decoded])
    y = data.y[index].astype(int)
    assert (y == np.array([e.label for e in decoded])).all()
    online = np.array([e.p_error for e in decoded])
    offline = fold.predict_proba(data.X[index])
    on, off = classification_metrics(online, y), classification_metrics(offline, y)
    latency = np.array([e.ready_at - e.onset for e in decoded])
    decode_ms = 1000 * np.array([e.decode_s for e in decoded])
    pre_ms = 1000 * np.array([e.preprocess_s for e in decoded])
    result = {
        "subject": fold.subject, "events": len(decoded), "distinct_epochs": int(len(set(index.tolist()))),
        "stream_rate_hz": stream.rate, "interval_s": args.interval, "late_markers": sum(p["late"] for p in played.values()),
        "online_accuracy": round(on["accuracy"], 4), "offline_accuracy": round(off["accuracy"], 4),
        "online_balanced_accuracy": round(on["balanced_accuracy"], 4), "offline_balanced_accuracy": round(off["balanced_accuracy"], 4),
        "judgement_agreement": round(float(np.mean((online >= 0.5) == (offline >= 0.5))), 4),
        "p_error_abs_difference": {"median": round(float(np.median(np.abs(online - offline))), 4), "max": round(float(np.abs(online - offline).max()), 4)},
        "marker_to_decoded_s": {"median": round(float(np.median(latency)), 4), "p95": round(float(np.percentile(latency, 95)), 4)},
        "epoch_window_s": epochs.attrs["n_times"] / epochs.attrs["sfreq"], "filter_lookahead_s": round(stream.pad_s, 4),
        "decode_ms": {"median": round(float(np.median(decode_ms)), 3), "p95": round(float(np.percentile(decode_ms, 95)), 3),
                      "max": round(float(decode_ms.max()), 3)},
        "preprocess_ms": {"median": round(float(np.median(pre_ms)), 2), "p95": round(float(np.percentile(pre_ms, 95)), 2)},
    }
    print(json.dumps(result, indent=2))
    print(f"-> {result_files.save('bench_live', result)}", file=sys.stderr)


if __name__ == "__main__":
    main()
