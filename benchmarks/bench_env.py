"""Benchmark: control steps per second of the pick-and-place task against stock robosuite Lift.

Both run headless with random actions in one process, in alternating blocks so that
machine noise hits both alike: the task through its gymnasium environment (physics plus
everything it measures per step: contacts, clearances, ideal-path progress, the three
rewards, the float32 observation), and stock ``Lift`` with ``Jaco`` and the same
controller (OSC_POSITION inside BASIC) stepped directly through robosuite. Reports the
median ratio of paired blocks (target >= 0.85) and reset times.

    .venv/bin/python benchmarks/bench_env.py [--pairs 10] [--steps 300]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "src"))

import result_files  # noqa: E402  (benchmarks/result_files.py, beside this script)

from rlihf_cli.sim.env import make_env  # noqa: E402
from rlihf_cli.sim.robosuite_quiet import robosuite  # noqa: E402
from rlihf_cli.sim.scene import controller_config  # noqa: E402


def stock_lift(hard_reset: bool):
    return robosuite().make(
        "Lift", robots="Jaco", controller_configs=controller_config("position"), has_renderer=False,
        has_offscreen_renderer=False, use_camera_obs=False, ignore_done=True, horizon=1000, hard_reset=hard_reset,
    )


def steps_per_second(step, sample, steps: int) -> float:
    """Steps per second of this process's CPU time (both sides are single-threaded; CPU time is
    less disturbed than wall time by other work on a shared machine)."""
    start = time.process_time()
    for _ in range(steps):
        step(sample())
    return steps / (time.process_time() - start)


def reset_seconds(reset, repeats: int = 5) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        reset()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=10)
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args()

    rng = np.random.default_rng(0)
    task = make_env()
    task.reset(seed=0)
    task.action_space.seed(0)
    lift = stock_lift(hard_reset=True)
    lift.reset()
    low, high = lift.action_spec
    lift_sample = lambda: rng.uniform(low, high)  # noqa: E731

    pairs = []
    for i in range(args.pairs):
        task.reset(seed=i)
        lift.reset()
        ours = steps_per_second(task.step, task.action_space.sample, args.steps)
        stock = steps_per_second(lift.step, lift_sample, args.steps)
        pairs.append({"task_steps_per_s": ours, "lift_steps_per_s": stock, "ratio": ours / stock})
        print(f"pair {i + 1}: task {ours:6.1f} steps/s, Lift {stock:6.1f} steps/s, ratio {ours / stock:.3f}", file=sys.stderr)

    lift_soft = stock_lift(hard_reset=False)
    result = {
        "pairs": pairs,
        "median_ratio": statistics.median(p["ratio"] for p in pairs),
        "task_steps_per_s": statistics.median(p["task_steps_per_s"] for p in pairs),
        "lift_steps_per_s": statistics.median(p["lift_steps_per_s"] for p in pairs),
        "task_reset_s": reset_seconds(lambda: task.reset(seed=0)),
        "lift_reset_s_hard": reset_seconds(lift.reset),
        "lift_reset_s_soft": reset_seconds(lift_soft.reset),
        "steps_per_block": args.steps,
    }
    out = result_files.save("env", result)
    print(
        f"task/Lift steps/s: median paired ratio {result['median_ratio']:.3f} "
        f"({result['task_steps_per_s']:.0f} vs {result['lift_steps_per_s']:.0f} steps/s); "
        f"reset {result['task_reset_s'] * 1000:.0f} ms (Lift: {result['lift_reset_s_hard'] * 1000:.0f} ms hard, "
        f"{result['lift_reset_s_soft'] * 1000:.0f} ms soft) -> {out}",
        file=sys.stderr,
    )


if __name__ == "__main__":
    main()
