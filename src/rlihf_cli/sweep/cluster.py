"""Ray for the sweep: an embedded local instance on this machine's loopback, or a running cluster.

With no ``--address`` (and no ``RAY_ADDRESS``) the sweep starts Ray itself on this machine and
stops it at the end. Everything of that instance listens on 127.0.0.1 only (its node address,
GCS, raylet, object manager, agents, workers; the dashboard is off) and it sends no usage
statistics. With ``--address auto`` / ``HOST:PORT`` / ``ray://HOST:PORT`` it joins a cluster
the user started (``ray start --head``), whose network settings are the user's.
"""

from __future__ import annotations

import ipaddress
import logging
import os
import socket
import sys
from contextlib import contextmanager, redirect_stdout
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from rlihf_cli.errors import BadInput

LOOPBACK = "127.0.0.1"
EMBEDDED_ENV = {
    "RAY_USAGE_STATS_ENABLED": "0",  # never report usage to the internet
    # Ray resolves "127.0.0.1" to the machine's outward address unless clusters are "off"; with
    # this (the Windows / macOS default) a local instance keeps the loopback as its node address,
    # and every server binds to it.
    "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",
}
CLUSTER_ENV = {"RAY_USAGE_STATS_ENABLED": "0"}
WORKER_ENV = {"RAY_ACCEL_ENV_VAR_OVERRIDE_ON_ZERO": "1"}
"""For every task's worker: a task that asked for no GPU sees none (CUDA_VISIBLE_DEVICES empty), so
that SB3 trains on the CPU there and on the GPU Ray assigned where --gpus-per-run asks for one."""


@dataclass(frozen=True)
class Cluster:
    embedded: bool
    address: str
    cpus: float
    gpus: float

    def describe(self) -> str:
        where = "an embedded local Ray on 127.0.0.1" if self.embedded else f"the Ray cluster at {self.address}"
        return f"{where}: {self.cpus:g} CPUs, {self.gpus:g} GPUs"


@contextmanager
def _environment(values: dict[str, str]) -> Iterator[None]:
    """Set environment variables for Ray's processes (they inherit them), restore them after."""
    saved = {name: os.environ.get(name) for name in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def _package_path() -> str:
    """PYTHONPATH for the embedded workers: the directory this rlihf_cli was imported from first,
    so that they run the same code as the driver (a checkout as well as an installed package)."""
    import rlihf_cli

    source = str(Path(rlihf_cli.__file__).resolve().parents[1])
    rest = os.environ.get("PYTHONPATH")
    return source + (os.pathsep + rest if rest else "")


def _check_reachable(address: str) -> None:
    """A clear sentence at once for an address nobody answers at (Ray itself waits and retries)."""
    if address == "auto":
        return
    host_port = address.removeprefix("ray://")
    host, _, port = host_port.rpartition(":")
    if not host or not port.isdigit():
        raise BadInput(f"--address must be auto, HOST:PORT or ray://HOST:PORT, not {address!r}.")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=3.0):
            pass
    except OSError as error:
        raise BadInput(f"--address {address}: nothing answers at {host}:{port} ({error.strerror or error}).") from None


def _is_loopback(address: str) -> bool:
    host = address.removeprefix("ray://").rpartition(":")[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _local_gpus(gpus_per_run: float) -> int:
    if gpus_per_run <= 0:
        return 0
    import torch

    if not torch.cuda.is_available():
        raise BadInput(f"--gpus-per-run {gpus_per_run:g}: this machine has no GPU that torch can use; give 0.")
    return torch.cuda.device_count()


@contextmanager
def connect(address: str | None, cpus_per_run: int, gpus_per_run: float, num_cpus: int | None = None) -> Iterator[Cluster]:
    """Start (or join) Ray for the length of the block; always stop (or leave) it afterwards."""
    address = address or os.environ.get("RAY_ADDRESS") or None
    embedded = address is None
    if embedded:
        num_gpus = _local_gpus(gpus_per_run)
        env = EMBEDDED_ENV | {"PYTHONPATH": _package_path()}
    else:
        _check_reachable(address)
        # a loopback address names a Ray on this machine: keep Ray from rewriting it to the outward one
        num_gpus, env = None, EMBEDDED_ENV if _is_loopback(address) else CLUSTER_ENV
    # Ray's driver prints the cluster's error messages (a worker died, ...) to stdout, which
    # carries only the report's key: they go to stderr with the rest of the human output.
    with _environment(env), redirect_stdout(sys.stderr):
        import ray

        try:
            if embedded:
                ray.init(address="local", num_cpus=num_cpus, num_gpus=num_gpus, include_dashboard=False, _node_ip_address=LOOPBACK,
                         log_to_driver=False, logging_level=logging.WARNING, runtime_env={"env_vars": WORKER_ENV})
            else:
                ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING, runtime_env={"env_vars": WORKER_ENV})
        except (ConnectionError, TimeoutError) as error:
            ray.shutdown()
            reason = str(error).splitlines()[0].split(". ")[0].rstrip(".")
            raise BadInput(f"--address {address}: no Ray cluster could be reached ({reason}).") from None
        try:
            resources = ray.cluster_resources()
            try:
                gcs = ray.get_runtime_context().gcs_address
            except Exception:  # Ray Client does not tell
                gcs = address
            cluster = Cluster(embedded, gcs, float(resources.get("CPU", 0)), float(resources.get("GPU", 0)))
            if embedded and cluster.address.rpartition(":")[0] != LOOPBACK:
                raise RuntimeError(f"the embedded Ray listens on {cluster.address}, not on {LOOPBACK}; was ray imported before rlihf set it up?")
            if cpus_per_run > cluster.cpus:
                raise BadInput(f"--cpus-per-run {cpus_per_run} is more than the {cluster.cpus:g} CPUs of {cluster.describe().split(':')[0]}.")
            if gpus_per_run > cluster.gpus:
                raise BadInput(f"--gpus-per-run {gpus_per_run:g}: {cluster.describe().split(':')[0]} has {cluster.gpus:g} GPUs; give 0 or add GPU nodes.")
            yield cluster
        finally:
            ray.shutdown()
