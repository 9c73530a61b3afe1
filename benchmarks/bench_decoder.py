"""Benchmark: EEGNet decoder training throughput, single-epoch inference latency and LOSO time.

Throughput and latency are measured in one process on the default cohort's epochs, for
rlihf's settings (torch threads set deliberately, freed memory kept for reuse) against a
reference run of the same network with torch's and glibc's defaults. The LOSO time is one full `rlihf pretrain-decoder`
on the default cohort (12 folds), skipped with --no-loso.

    .venv/bin/python benchmarks/bench_decoder.py [--threads 2] [--no-loso]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT / "src"))

import result_files  # noqa: E402  (benchmarks/result_files.py, beside this script)

from rlihf_cli.artefacts import EpochSet  # noqa: E402
from rlihf_cli.eeg.decoder import class_weights, keep_freed_memory, load_cohort  # noqa: E402
from rlihf_cli.eeg.decoder_config import DecoderConfig  # noqa: E402
from rlihf_cli.eeg.fold_decoder import FoldDecoder  # noqa: E402
from rlihf_cli.eeg.eegnet import EEGNet  # noqa: E402
from rlihf_cli.store import Store  # noqa: E402

DEFAULT_THREADS = torch.get_num_threads()  # read before anything sets it


def train_throughput(X: np.ndarray, y: np.ndarray, config: DecoderConfig, threads: int | None, batches: int = 25) -> float:
    """Samples per second of the training step (forward, backward, Adam, max-norm)."""
    torch.set_num_threads(threads or DEFAULT_THREADS)
    torch.manual_seed(0)
    model = EEGNet(config.shape(X.shape[1], X.shape[2], 256.0))
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr)
    loss_fn = torch.nn.CrossEntropyLoss(weight=class_weights(y))
    X_t, y_t = torch.from_numpy(X * np.float32(1e6)), torch.from_numpy(y)
    model.train()
    for i in range(batches + 3):
        if i == 3:
            start = time.perf_counter()
        idx = torch.randint(0, len(y), (config.batch_size,))
        optimiser.zero_grad()
        loss_fn(model(X_t[idx]), y_t[idx]).backward()
        optimiser.step()
        model.apply_max_norm()
    return batches * config.batch_size / (time.perf_counter() - start)


def latency_ms(predict, x, calls: int = 300) -> tuple[float, float]:
    for _ in range(10):
        predict(x)
    times = []
    for _ in range(calls):
        start = time.perf_counter()
        predict(x)
        times.append((time.perf_counter() - start) * 1000)
    return float(np.median(times)), float(np.percentile(times, 95))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--no-loso", action="store_true")
    args = parser.parse_args()

    rlihf = [sys.executable, "-m", "rlihf_cli"]
    cohort_dir = ROOT / "data" / "bench" / "synthetic-12x20"
    store_dir = ROOT / "data" / "bench" / "store"
    subprocess.run([*rlihf, "synth-eeg", str(cohort_dir), "-q"], check=True, stdout=subprocess.DEVNULL)
    key = subprocess.run([*rlihf, "preprocess", str(cohort_dir), "--store", str(store_dir), "-q"], check=True, capture_output=True, text=True).stdout.strip()
    cohort = load_cohort(EpochSet.resolve(Store(store_dir), key))
    config = DecoderConfig()
    X = cohort.X[:2000]
    y = cohort.y[:2000]

    result: dict = {"threads": args.threads, "torch_default_threads": DEFAULT_THREADS}
    # the reference (torch and glibc defaults) first: rlihf's memory setting cannot be undone in-process
    reference = [train_throughput(X, y, config, None) for _ in range(3)]
    keep_freed_memory()
    ours = [train_throughput(X, y, config, args.threads) for _ in range(3)]
    result["train_samples_per_s_torch_default"] = float(np.median(reference))
    result["train_samples_per_s"] = float(np.median(ours))
    result["train_samples_per_s_1_thread"] = train_throughput(X, y, config, 1)  # what each of two parallel folds gets
    result["train_ratio"] = result["train_samples_per_s"] / result["train_samples_per_s_torch_default"]

    torch.set_num_threads(args.threads)
    model = EEGNet(config.shape(X.shape[1], X.shape[2], cohort.sfreq)).eval()
    fold = FoldDecoder("bench", model, config.scale, cohort.ch_names)
    result["inference_ms_median"], result["inference_ms_p95"] = latency_ms(fold.predict_proba, X[0])
    torch.set_num_threads(DEFAULT_THREADS)
    x_ref = torch.from_numpy(X[:1] * np.float32(1e6))
    with torch.no_grad():
        result["inference_ms_median_reference"], result["inference_ms_p95_reference"] = latency_ms(model, x_ref)

    if not args.no_loso:
        with tempfile.TemporaryDirectory(prefix="rlihf-bench-") as tmp:
            subprocess.run([*rlihf, "preprocess", str(cohort_dir), "--store", tmp, "-q"], check=True, stdout=subprocess.DEVNULL)
            start = time.perf_counter()
            subprocess.run([*rlihf, "pretrain-decoder", "--store", tmp, "--threads", str(args.threads), "--folds-parallel", "2", "-q"], check=True, stdout=subprocess.DEVNULL)
            result["loso_12_folds_s"] = time.perf_counter() - start

    result_files.save("decoder", result)
    print(
        f"decoder: training {result['train_samples_per_s']:.0f} samples/s with {args.threads} threads vs "
        f"{result['train_samples_per_s_torch_default']:.0f} with torch defaults ({DEFAULT_THREADS} threads), ratio {result['train_ratio']:.2f}, "
        f"{result['train_samples_per_s_1_thread']:.0f} with 1 thread; "
        f"single-epoch inference {result['inference_ms_median']:.2f} ms median, {result['inference_ms_p95']:.2f} ms p95 "
        f"(reference forward {result['inference_ms_median_reference']:.2f} / {result['inference_ms_p95_reference']:.2f} ms)"
        + (f"; LOSO 12 folds {result['loso_12_folds_s'] / 60:.1f} min" if "loso_12_folds_s" in result else "")
    )


if __name__ == "__main__":
    main()
