"""`rlihf sweep` on a real, embedded Ray (2 CPUs): the smoke preset against the CLI, cache hits,
a dry run of a half-finished store, a worker killed mid-run, a run that fails, loopback only.

Each sweep runs as its own process, as a user runs it, so that its Ray starts and stops with it.
These are the slowest tests of the suite (about a minute per sweep on 2 shared cores).
"""

from __future__ import annotations

import ipaddress
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

import pytest

from rlihf_cli.artefacts import Decoder, Policy
from rlihf_cli.store import Store

pytestmark = pytest.mark.ray

SMOKE_TRAIN = ("--steps", "300", "--eval-every", "150", "--horizon", "100", "--learning-starts", "50", "--batch-size", "32",
               "--net-arch", "32,32", "--threads", "1")
"""The smoke preset's runs, spelled as `rlihf train` options."""


def sweep(*args, timeout: float = 400) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rlihf_cli", "sweep", *map(str, args)], capture_output=True, text=True, timeout=timeout)


def start_sweep(*args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "rlihf_cli", "sweep", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def keys(root: Path) -> dict[str, set[str]]:
    return {kind: {m["key"] for m in Store(root).manifests(kind)} for kind in ("epochs", "decoder", "policy", "evaluation", "report")}


def copy_inputs(source: Path, target: Path, kinds=("epochs", "decoder")) -> Path:
    for kind in kinds:
        shutil.copytree(source / kind, target / kind)
    return target


@pytest.fixture(scope="module")
def smoke(tiny_cohort_master, tmp_path_factory):
    """The smoke preset, swept once into a fresh store holding only the tiny cohort's epoch set."""
    root = tmp_path_factory.mktemp("sweep") / "store"
    pre = subprocess.run([sys.executable, "-m", "rlihf_cli", "preprocess", tiny_cohort_master, "--store", root, "-q"],
                         capture_output=True, text=True, check=True)
    started = time.perf_counter()
    result = sweep("--preset", "smoke", "--store", root, "--out", root.parent / "report")
    return {"root": root, "result": result, "epochs": pre.stdout.strip(), "wall_s": time.perf_counter() - started}


# -- /proc: processes and their sockets ----------------------------------------------------------------


def descendants(pid: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError):
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found


def _address(hex_text: str) -> str:
    raw = bytes.fromhex(hex_text)
    if len(raw) == 4:
        return socket.inet_ntop(socket.AF_INET, raw[::-1])
    return socket.inet_ntop(socket.AF_INET6, b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4)))


def inet_sockets() -> dict[str, tuple[str, str, str, str]]:
    """inode -> (protocol, local address, remote address, TCP state) of every IPv4/IPv6 socket."""
    table = {}
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        for line in Path(f"/proc/net/{proto}").read_text().splitlines()[1:]:
            f = line.split()
            table[f[9]] = (proto, _address(f[1].split(":")[0]), _address(f[2].split(":")[0]), f[3])
    return table


def sockets_of(pids: set[int]) -> list[tuple[int, str, str, str, str]]:
    inodes = {}
    for pid in pids:
        try:
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                target = os.readlink(fd)
                if target.startswith("socket:["):
                    inodes[target[8:-1]] = pid
        except OSError:
            continue
    table = inet_sockets()
    return [(pid, *table[inode]) for inode, pid in inodes.items() if inode in table]


def is_loopback(address: str) -> bool:
    ip = ipaddress.ip_address(address)
    return ip.is_loopback or (ip.version == 6 and ip.ipv4_mapped is not None and ip.ipv4_mapped.is_loopback)


def running(pid: int) -> bool:
    """The process exists and is not a zombie."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def lock_holder(lock: Path) -> int | None:
    """The process that has ``lock`` open: the worker building that artefact."""
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if any(os.readlink(fd) == str(lock) for fd in (entry / "fd").iterdir()):
                    return int(entry.name)
            except OSError:
                continue
    return None


# -- the tests -------------------------------------------------------------------------------------------


def test_smoke_sweep_gives_the_keys_and_episode_logs_of_the_same_runs_through_the_cli(smoke, cli, tiny_cohort_master, tmp_path):
    result, root = smoke["result"], smoke["root"]
    assert result.returncode == 0, result.stderr
    swept = keys(root)
    assert [len(swept[k]) for k in ("decoder", "policy", "evaluation", "report")] == [1, 3, 3, 1]
    assert result.stdout.strip() == next(iter(swept["report"]))  # the report's key, alone on stdout
    assert (root.parent / "report" / "report.html").is_file()

    # the same runs, one by one through the CLI, into a store of their own
    mine = tmp_path / "cli-store"
    run = lambda *args: cli(*args, "--store", mine, "-q")  # noqa: E731
    code, out, err = run("preprocess", tiny_cohort_master)
    assert code == 0 and out.strip() == smoke["epochs"], err
    code, out, err = run("pretrain-decoder", "--max-epochs", "1", "--patience", "1", "--threads", "1", "--folds-parallel", "1")
    assert code == 0, err
    decoder = Decoder.resolve(Store(mine), out.strip())
    best = max((r["balanced_accuracy"], r["subject"]) for r in decoder.metrics() if r["model"] == "eegnet")[1]
    policies = []
    for reward in ("sparse", "dense", "rlihf"):
        code, out, err = run("train", "--reward", reward, *(("--subject", best) if reward == "rlihf" else ()), *SMOKE_TRAIN)
        assert code == 0, err
        policies.append(out.strip())
    evaluations = []
    for key in policies:
        code, out, err = run("evaluate", "--policy", key, "--rollouts", "1")
        assert code == 0, err
        evaluations.append(out.strip())
    code, out, err = cli("report", *[a for k in evaluations for a in ("--evaluations", k)], "--store", mine, "--out", tmp_path / "r", "-q")
    assert code == 0, err
    assert keys(mine) == swept
    for key in policies:
        by_sweep = (root / "policy" / key / Policy.EPISODES).read_bytes()
        assert by_sweep == (mine / "policy" / key / Policy.EPISODES).read_bytes()
        assert len(by_sweep.splitlines()) == 1 + 3  # header and three 100-step episodes


def test_second_sweep_of_a_finished_protocol_is_all_cache_hits_in_under_10_s(smoke):
    assert smoke["result"].returncode == 0, smoke["result"].stderr
    before = keys(smoke["root"])
    started = time.perf_counter()
    again = sweep("--preset", "smoke", "--store", smoke["root"], "--out", smoke["root"].parent / "again")
    elapsed = time.perf_counter() - started
    assert again.returncode == 0, again.stderr
    assert elapsed < 10, f"{elapsed:.1f} s"
    assert "0 to run" in again.stderr and "all nodes were in the store" in again.stderr and "embedded" not in again.stderr
    assert again.stdout == smoke["result"].stdout and keys(smoke["root"]) == before


def test_dry_run_on_a_half_finished_store_lists_exactly_the_missing_nodes(smoke, cli, tmp_path):
    root = shutil.copytree(smoke["root"], tmp_path / "half", ignore=shutil.ignore_patterns(".work", ".locks"))
    store = Store(root)
    rlihf = next(m for m in store.manifests("policy") if m["config"]["reward"] == "rlihf")
    dense = next(m for m in store.manifests("policy") if m["config"]["reward"] == "dense")
    evaluation_of = {m["inputs"]["policy"]: m["key"] for m in store.manifests("evaluation")}
    missing = {("policy", rlihf["key"]), ("evaluation", evaluation_of[rlihf["key"]]), ("evaluation", evaluation_of[dense["key"]]),
               ("report", next(iter(keys(root)["report"])))}
    for kind, key in missing:
        shutil.rmtree(root / kind / key)
    code, out, err = cli("sweep", "--preset", "smoke", "--store", root, "--dry-run")
    assert code == 0, err
    rows = [line for line in err.splitlines() if re.search(r"│ [0-9a-f]{12} ", line)]
    pending = {(line.split("│")[1].strip(), re.search(r"│ ([0-9a-f]{12}) ", line).group(1)) for line in rows if "│ pending " in line}
    assert pending == {(kind, key[:12]) for kind, key in missing}
    assert len(rows) == 8 and sum("│ cached " in line for line in rows) == 4
    assert keys(root)["policy"] == {m["key"] for m in Store(smoke["root"]).manifests("policy")} - {rlihf["key"]}  # nothing ran


def test_worker_killed_mid_run_is_retried_and_resumes_from_its_checkpoint_on_loopback_only(smoke, tmp_path):
    assert smoke["result"].returncode == 0, smoke["result"].stderr
    root = copy_inputs(smoke["root"], tmp_path / "store")
    proc = start_sweep("--preset", "smoke", "--store", root, "--out", tmp_path / "report")
    seen_pids, seen_sockets, killed = set(), set(), None
    deadline = time.monotonic() + 300
    try:
        while proc.poll() is None and time.monotonic() < deadline:
            pids = descendants(proc.pid)
            seen_pids |= pids
            seen_sockets |= set(sockets_of(pids | {proc.pid}))
            if killed is None and (root / ".work").is_dir():
                for pointer in (root / ".work").glob("*/resume/LATEST"):  # a training run past its first checkpoint
                    work = pointer.parents[1]
                    pid = lock_holder(root / ".locks" / f"{work.name}.lock")
                    if pid in pids:
                        os.kill(pid, signal.SIGKILL)
                        state = pointer.parent / pointer.read_text().strip() / "state.json"
                        killed = (work.name, pid, json.loads(state.read_text())["step"])
                        break
            time.sleep(0.05)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert killed is not None, "no training run reached a checkpoint while the test watched"
    key, pid, step = killed
    assert proc.returncode == 0, err
    assert out.strip() == smoke["result"].stdout.strip()  # the same report as the sweep that was not disturbed
    assert keys(root) == keys(smoke["root"])
    assert re.search(r"retried after its worker was lost \(attempt 2", err), err
    assert f"resuming from the checkpoint at step {step}" in err, err
    summary = Policy.load(root / "policy" / key).summary
    assert step in summary["resumed_from"]  # the run records where it resumed
    reference = next(m for m in Store(smoke["root"]).manifests("policy") if m["key"] == key)["summary"]
    assert (summary["weights_sha256"], summary["replay_buffer_sha256"]) == (reference["weights_sha256"], reference["replay_buffer_sha256"])
    # every socket of the driver and of every Ray process it started is on the loopback
    assert len(seen_pids) >= 4 and seen_sockets
    listening = [s for s in seen_sockets if s[1].startswith("udp") or s[4] == "0A"]
    assert listening and all(is_loopback(s[2]) for s in listening), [s for s in listening if not is_loopback(s[2])]
    connected = [s for s in seen_sockets if s[1].startswith("tcp") and s[4] != "0A"]
    assert all(is_loopback(s[3]) for s in connected if s[3] not in ("0.0.0.0", "::")), connected
    # and the embedded Ray stopped with the sweep
    time.sleep(1.0)
    alive = [p for p in seen_pids if running(p)]
    assert not alive, f"left running: {alive}"


FAILING_PROTOCOL = """
name = "two-subjects"
seeds = [0]
[subjects]
select = "listed"
ids = ["1", "2"]
[decoder]
max_epochs = 1
patience = 1
[budget]
steps = 200
eval_every = 100
[train]
horizon = 100
learning_starts = 50
batch_size = 32
net_arch = [32, 32]
feedback = "lookup"
[[conditions]]
reward = "rlihf"
w_hf = [0.1]
[evaluation]
rollouts = 1
references = ["random"]
"""


def test_a_failing_run_is_reported_the_rest_complete_and_a_rerun_runs_only_it(smoke, cli, tmp_path):
    assert smoke["result"].returncode == 0, smoke["result"].stderr
    root = copy_inputs(smoke["root"], tmp_path / "store")
    protocol = tmp_path / "two.toml"
    protocol.write_text(FAILING_PROTOCOL)
    fold = next((root / "decoder").glob("*/folds/sub-02.pt"))
    weights = fold.read_bytes()
    fold.write_bytes(b"subject 02's decoder, made unusable on purpose")

    first = sweep("--protocol", protocol, "--store", root, "--out", tmp_path / "report", "--max-parallel", "1")
    assert first.returncode == 1, first.stderr
    assert re.search(r"failed: policy rlihf w_hf=0\.1 subject 02 seed 0: \w+", first.stderr), first.stderr
    assert "skipped: evaluation of policy rlihf w_hf=0.1 subject 02 seed 0" in first.stderr
    assert "skipped: report" in first.stderr and first.stdout == ""
    done = Store(root)
    assert [m["config"]["subject"] for m in done.manifests("policy")] == ["01"]
    assert sorted(m["summary"]["reward"] for m in done.manifests("evaluation")) == ["random", "rlihf"]
    assert not (root / "report").exists()
    built = sorted((datetime.fromisoformat(m["created_at"]).timestamp() - m["wall_time_s"], datetime.fromisoformat(m["created_at"]).timestamp())
                   for m in done.manifests() if m["kind"] in ("policy", "evaluation"))
    assert all(start >= end_before for (_, end_before), (start, _) in zip(built, built[1:])), built  # --max-parallel 1: one at a time

    fold.write_bytes(weights)
    code, out, err = cli("sweep", "--protocol", protocol, "--store", root, "--dry-run")
    assert code == 0, err
    pending = {line.split("│")[1].strip() + " " + line.split("│")[3].strip() for line in err.splitlines() if "│ pending " in line}
    assert pending == {"policy 02", "evaluation 02", "report "}
    before = {m["key"] for m in done.manifests()}
    second = sweep("--protocol", protocol, "--store", root, "--out", tmp_path / "report")
    assert second.returncode == 0, second.stderr
    new = {m["key"]: m["kind"] for m in done.manifests() if m["key"] not in before}
    assert sorted(new.values()) == ["evaluation", "policy", "report"] and second.stdout.strip() in new
    assert "subject 01" not in second.stderr.split("running on")[-1]  # nothing of subject 01 ran again


def test_ctrl_c_cancels_the_tasks_keeps_what_finished_and_stops_ray(smoke, tmp_path):
    assert smoke["result"].returncode == 0, smoke["result"].stderr
    root = copy_inputs(smoke["root"], tmp_path / "store")
    proc = start_sweep("--preset", "smoke", "--store", root, "--out", tmp_path / "report")
    seen, deadline = set(), time.monotonic() + 300
    try:
        while proc.poll() is None and time.monotonic() < deadline:
            seen |= descendants(proc.pid)
            if (root / ".work").is_dir() and list((root / ".work").glob("*/resume/LATEST")):
                break  # a training run is past its first checkpoint
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "cancelled" in err and out == ""
    interrupted = [p.parents[1].name for p in (root / ".work").glob("*/resume/LATEST")]
    assert interrupted and not any((root / "policy" / key).exists() for key in interrupted)  # unfinished: only its checkpoint
    staging = root / ".staging"
    assert not staging.exists() or not list(staging.iterdir())
    assert Store(root).verify(Store(root).manifests("decoder")[0]) == []
    time.sleep(1.0)
    assert len(seen) >= 4 and not [p for p in seen if running(p)]
