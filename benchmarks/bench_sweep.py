"""Benchmark: four training runs through `rlihf sweep` on 2 Ray workers against the same runs one after another through the CLI.

Four SAC runs of ``--steps`` steps (sparse and dense, seeds 0 and 1; SB3's default settings,
1000-step episodes, 1 thread, one checkpoint), each evaluated with one rollout, then the
report: (a) as `rlihf train` / `rlihf evaluate` / `rlihf report` commands one after
another, each its own process as in a shell loop; (b) as one `rlihf sweep` on an embedded
Ray with 2 CPUs. Each in a fresh store; their artefact keys must agree. Target: wall-time
speed-up >= 1.8 on 2 cores. Also measured, in this process: Ray's start-up and shutdown
(the embedded instance the sweep uses), the round trip of an empty task on a warm worker,
and a fresh worker's first task that imports the training stage (what every sweep task
pays once per worker, and every CLI command pays once).

    .venv/bin/python benchmarks/bench_sweep.py [--steps 2000]
"""

from __future__ import annotations

import argparse
import statistics
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "src"))

import result_files  # noqa: E402  (benchmarks/result_files.py, beside this script)

from rlihf_cli.store import Store  # noqa: E402

PROTOCOL = """
name = "bench"
seeds = [0, 1]
[budget]
steps = {steps}
eval_every = {steps}
[[conditions]]
reward = "sparse"
[[conditions]]
reward = "dense"
[evaluation]
rollouts = 1
"""


class OtherLoad:
    """Cores that processes outside this benchmark kept busy during a phase (this machine is shared).

    All CPU time from /proc/stat, less what this process and its descendants used (sampled
    from /proc/PID/stat every half second, so that Ray's workers count as ours too).
    """

    def __init__(self):
        self.ours: dict[int, float] = {}
        self.stop = threading.Event()

    @staticmethod
    def busy_s() -> float:
        user, nice, system, idle, iowait, irq, softirq = map(int, Path("/proc/stat").read_text().split()[1:8])
        return (user + nice + system + irq + softirq) / os.sysconf("SC_CLK_TCK")

    def sample(self) -> None:
        """Record the CPU seconds of this process and of every descendant (each one's highest reading)."""
        tick = os.sysconf("SC_CLK_TCK")
        children: dict[int, list[int]] = {}
        cpu: dict[int, float] = {}
        for entry in Path("/proc").iterdir():
            if entry.name.isdigit():
                try:
                    fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
                except OSError:
                    continue
                children.setdefault(int(fields[1]), []).append(int(entry.name))
                cpu[int(entry.name)] = (int(fields[11]) + int(fields[12])) / tick  # utime + stime
        family, todo = set(), [os.getpid()]
        while todo:
            pid = todo.pop()
            family.add(pid)
            todo += [c for c in children.get(pid, []) if c not in family]
        for pid in family:
            self.ours[pid] = max(self.ours.get(pid, 0.0), cpu.get(pid, 0.0))

    def __enter__(self) -> "OtherLoad":
        self.ours = {}
        self.sample()
        self.start_ours, self.start_busy, self.started = sum(self.ours.values()), self.busy_s(), time.perf_counter()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()
        return self

    def _loop(self) -> None:
        while not self.stop.wait(0.5):
            self.sample()

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join()
        self.sample()
        elapsed = time.perf_counter() - self.started
        ours = sum(self.ours.values()) - self.start_ours
        self.cores = max(0.0, (self.busy_s() - self.start_busy - ours) / elapsed)


def rlihf(*args: str) -> str:
    done = subprocess.run([sys.executable, "-m", "rlihf_cli", *args], capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"rlihf {' '.join(args)} failed:\n{done.stderr}")
    return done.stdout.strip()


def one_after_another(root: Path, steps: int) -> float:
    started = time.perf_counter()
    evaluations = []
    for seed in (0, 1):
        for reward in ("sparse", "dense"):
            policy = rlihf("train", "--reward", reward, "--seed", str(seed), "--steps", str(steps), "--eval-every", str(steps),
                           "--threads", "1", "--store", str(root), "-q")
            evaluations.append(rlihf("evaluate", "--policy", policy, "--rollouts", "1", "--store", str(root), "-q"))
    rlihf("report", *[a for k in evaluations for a in ("--evaluations", k)], "--store", str(root), "--out", str(root / "out"), "-q")
    return time.perf_counter() - started


def through_the_sweep(root: Path, protocol: Path) -> float:
    started = time.perf_counter()
    rlihf("sweep", "--protocol", str(protocol), "--store", str(root), "--out", str(root / "out"), "-q")
    return time.perf_counter() - started


def ray_overheads(rounds: int = 20) -> dict:
    from rlihf_cli.sweep import cluster

    started = time.perf_counter()
    with cluster.connect(None, 1, 0, num_cpus=2):
        import ray

        ready = time.perf_counter()

        @ray.remote(num_cpus=1)
        def empty():
            return None

        @ray.remote(num_cpus=1)
        def import_stage():
            import robosuite  # noqa: F401  what a training task imports before its first step
            import stable_baselines3  # noqa: F401
            import torch  # noqa: F401

            from rlihf_cli.rl import train  # noqa: F401

        tick = time.perf_counter()
        ray.get(import_stage.remote())
        cold = time.perf_counter() - tick
        ray.get(empty.remote())
        trips = []
        for _ in range(rounds):
            tick = time.perf_counter()
            ray.get(empty.remote())
            trips.append(time.perf_counter() - tick)
        closing = time.perf_counter()
    stopped = time.perf_counter()
    return {"start_s": ready - started, "stop_s": stopped - closing, "empty_task_ms": 1000 * statistics.median(trips),
            "fresh_worker_first_task_s": cold}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        protocol = tmp / "bench.toml"
        protocol.write_text(PROTOCOL.format(steps=args.steps))
        overheads = ray_overheads()
        print(f"Ray: start {overheads['start_s']:.1f} s, stop {overheads['stop_s']:.1f} s, empty task {overheads['empty_task_ms']:.1f} ms, "
              f"fresh worker's first task {overheads['fresh_worker_first_task_s']:.1f} s", file=sys.stderr)
        with OtherLoad() as cli_load:
            sequential = one_after_another(tmp / "cli", args.steps)
        print(f"one after another through the CLI: {sequential:.1f} s (other processes kept {cli_load.cores:.2f} cores busy)", file=sys.stderr)
        with OtherLoad() as sweep_load:
            swept = through_the_sweep(tmp / "sweep", protocol)
        print(f"through the sweep on 2 workers: {swept:.1f} s (other processes kept {sweep_load.cores:.2f} cores busy)", file=sys.stderr)
        keys = [{m["key"] for m in Store(tmp / side).manifests()} for side in ("cli", "sweep")]
        if keys[0] != keys[1]:
            raise SystemExit("the sweep and the CLI made different artefacts")
        train_s = sorted(m["wall_time_s"] for m in Store(tmp / "sweep").manifests("policy"))
    result = {
        "runs": 4, "steps_per_run": args.steps, "threads": 1, "workers": 2,
        "cli_one_after_another_s": round(sequential, 1), "sweep_s": round(swept, 1), "speed_up": round(sequential / swept, 2),
        "same_keys": True, "sweep_train_wall_s": train_s, "ray": {k: round(v, 3) for k, v in overheads.items()},
        "other_processes_cores": {"cli": round(cli_load.cores, 2), "sweep": round(sweep_load.cores, 2), "of": os.cpu_count()},
    }
    out = result_files.save("sweep", result)
    print(f"speed-up {result['speed_up']:.2f}x (target >= 1.8) with the same {len(keys[0])} artefacts -> {out}", file=sys.stderr)


if __name__ == "__main__":
    main()
