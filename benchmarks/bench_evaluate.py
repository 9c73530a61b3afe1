"""Benchmark: `rlihf evaluate --jobs N` against one process, on the same checkpoints.

A small SAC policy is trained once (a few checkpoints); then, in alternating rounds, its
checkpoints are rolled out under the unified reward in one process and in ``--jobs``
worker processes. Reports the median wall-time speed-up of paired rounds (at most
``min(jobs, cores)``; worker start-up costs a few seconds per evaluation) and checks that
both give the same rollouts. The full protocol evaluates 190 policies x 15 checkpoints.

    .venv/bin/python benchmarks/bench_evaluate.py [--jobs 2] [--checkpoints 4] [--rounds 2]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "src"))

import result_files  # noqa: E402  (benchmarks/result_files.py, beside this script)

from rlihf_cli.artefacts import Evaluation  # noqa: E402
from rlihf_cli.progress import Silent  # noqa: E402
from rlihf_cli.rl.evaluate import EvaluationConfig, _evaluate  # noqa: E402
from rlihf_cli.rl.sac_settings import SACSettings  # noqa: E402
from rlihf_cli.rl.train import run  # noqa: E402
from rlihf_cli.rl.train_config import TrainConfig  # noqa: E402
from rlihf_cli.sim.env import TaskConfig  # noqa: E402
from rlihf_cli.sim.observer import ObserverConfig  # noqa: E402
from rlihf_cli.sim.scene import SceneConfig  # noqa: E402
from rlihf_cli.store import Store  # noqa: E402


def timed_evaluation(targets, task, config, jobs: int, staging: Path) -> tuple[float, str]:
    staging.mkdir(parents=True)
    start = time.perf_counter()
    _evaluate(targets, task, config, ObserverConfig(), Silent(), "bench", staging, jobs)
    return time.perf_counter() - start, (staging / Evaluation.ROLLOUTS).read_text()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--checkpoints", type=int, default=4)
    parser.add_argument("--rollouts", type=int, default=2)
    parser.add_argument("--horizon", type=int, default=300)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()

    task = TaskConfig(scene=SceneConfig(horizon=args.horizon))
    config = EvaluationConfig(rollouts=args.rollouts)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        training = TrainConfig(reward="dense", steps=100 * args.checkpoints, eval_every=100, task=task,
                               sac=SACSettings(learning_starts=50, batch_size=64))
        policy = run(training, Store(root / "store"))
        targets = [(step, str(path)) for step, path in policy.checkpoints()]
        rounds = []
        for i in range(args.rounds):
            serial, serial_rows = timed_evaluation(targets, task, config, 1, root / f"serial{i}")
            parallel, parallel_rows = timed_evaluation(targets, task, config, args.jobs, root / f"parallel{i}")
            if serial_rows != parallel_rows:
                raise SystemExit("--jobs changed the rollouts: the benchmark's premise does not hold")
            rounds.append({"serial_s": serial, "parallel_s": parallel, "speedup": serial / parallel})
            print(f"round {i + 1}: one process {serial:5.1f} s, {args.jobs} workers {parallel:5.1f} s, "
                  f"speed-up {serial / parallel:.2f}", file=sys.stderr)
    steps = len(targets) * args.rollouts * args.horizon
    result = {
        "rounds": rounds,
        "median_speedup": statistics.median(r["speedup"] for r in rounds),
        "jobs": args.jobs,
        "cores": os.cpu_count(),
        "rollout_steps_per_evaluation": steps,
        "serial_steps_per_s": steps / statistics.median(r["serial_s"] for r in rounds),
    }
    out = result_files.save("evaluate", result)
    print(f"evaluate --jobs {args.jobs}: median speed-up {result['median_speedup']:.2f} over one process "
          f"({result['cores']} cores; one process {result['serial_steps_per_s']:.0f} steps/s) -> {out}", file=sys.stderr)


if __name__ == "__main__":
    main()
