"""Benchmark: `rlihf preprocess` on the default cohort (12 subjects x 20 min) against a plain MNE script.

Both run as child processes on the same files, alternating which goes first; the median of
the paired ratios (each pair runs back to back, sharing the machine's load) is reported with
the peak resident memory of the rlihf run. The cohort is written once to data/bench/ (same
seed, so later runs reuse it).

    .venv/bin/python benchmarks/bench_preprocess.py [--repeats 5] [--subjects 12] [--minutes 20]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import result_files  # (benchmarks/result_files.py, beside this script)

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def timed(cmd: list[str]) -> tuple[float, float]:
    """Wall seconds and peak RSS (MiB) of one child process."""
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    elapsed = time.perf_counter() - start
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"benchmark command failed: {' '.join(cmd)}")
    return elapsed, usage.ru_maxrss / 1024.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--subjects", type=int, default=12)
    parser.add_argument("--minutes", type=float, default=20.0)
    args = parser.parse_args()

    rlihf = [sys.executable, "-m", "rlihf_cli"]
    cohort = ROOT / "data" / "bench" / f"synthetic-{args.subjects}x{args.minutes:g}"
    subprocess.run([*rlihf, "synth-eeg", str(cohort), "--subjects", str(args.subjects), "--minutes", str(args.minutes), "-q"], check=True, stdout=subprocess.DEVNULL)

    ours, plain, memory = [], [], []
    with tempfile.TemporaryDirectory(prefix="rlihf-bench-") as tmp:

        def run_ours(i: int) -> None:
            store = Path(tmp) / f"store{i}"
            t, rss = timed([*rlihf, "preprocess", str(cohort), "--store", str(store), "--quiet"])
            ours.append(t)
            memory.append(rss)
            shutil.rmtree(store)

        def run_plain(i: int) -> None:
            out = Path(tmp) / f"plain{i}.h5"
            plain.append(timed([sys.executable, str(HERE / "plain_mne_preprocess.py"), str(cohort), str(out)])[0])
            out.unlink()

        for i in range(args.repeats):  # alternate which goes first, so drift in machine load hits both
            for step in (run_ours, run_plain) if i % 2 == 0 else (run_plain, run_ours):
                step(i)
            print(f"run {i + 1}/{args.repeats}: rlihf {ours[-1]:.1f} s ({memory[-1]:.0f} MiB), plain MNE {plain[-1]:.1f} s", file=sys.stderr)

    median = lambda xs: sorted(xs)[len(xs) // 2]  # noqa: E731
    paired = [a / b for a, b in zip(ours, plain)]  # each pair ran back to back, so share the machine's load
    result = {
        "cohort": f"{args.subjects} subjects x {args.minutes:g} min at 1000 Hz",
        "rlihf_preprocess_s": median(ours),
        "plain_mne_s": median(plain),
        "ratio": median(paired),
        "paired_ratios": paired,
        "ratio_of_best": min(ours) / min(plain),
        "peak_rss_mib": max(memory),
        "runs": {"rlihf": ours, "plain": plain},
    }
    result_files.save("preprocess", result)
    print(f"preprocess (median of {args.repeats}): rlihf {result['rlihf_preprocess_s']:.1f} s vs plain MNE {result['plain_mne_s']:.1f} s; "
          f"median paired ratio {result['ratio']:.3f} (target <= 1.1; ratio of best runs {result['ratio_of_best']:.3f}); "
          f"peak memory {result['peak_rss_mib']:.0f} MiB (target < 1536)")


if __name__ == "__main__":
    main()
