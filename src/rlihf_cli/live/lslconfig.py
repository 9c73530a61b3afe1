"""The LSL configuration this tool runs under: every packet stays on the loopback interface.

liblsl discovers streams by UDP multicast and broadcast, and reads its settings once, from
the file that the environment variable ``LSLAPICFG`` names (else ``lsl_api.cfg`` in the
working directory, ``~/lsl_api/`` or ``/etc/lsl_api/``). :func:`configure` writes a
loopback-only file and points ``LSLAPICFG`` at it; it must run before ``mne_lsl`` is first
imported, which loads liblsl. A lab that streams over its own network sets ``LSLAPICFG``
to its own file before starting rlihf, and that file is then used unchanged.

The file restricts what liblsl lets a config restrict: discovery to this machine's scope
and to 127.0.0.1 only (no broadcast, no multicast groups), the multicast responders to
127.0.0.1, no IPv6. liblsl 1.17 binds an outlet's TCP data acceptor and its UDP time
service to the wildcard address with no setting to change that; those sockets only listen,
and every connection this tool makes goes to the address discovery answered from, 127.0.0.1.
:func:`sockets_of` lists a process's sockets so that tests can check all of this.
"""

from __future__ import annotations

import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

CONFIG_ENV = "LSLAPICFG"

LOOPBACK_CONFIG = """\
; written by rlihf: LSL on this machine's loopback interface only
[ports]
IPv6 = disable

[multicast]
ResolveScope = machine
ListenAddress = 127.0.0.1
MachineAddresses = {127.0.0.1}
AddressesOverride = {127.0.0.1}
Interfaces = {127.0.0.1}

[lab]
KnownPeers = {127.0.0.1}
SessionID = rlihf

[log]
level = -2
"""


def config_path() -> Path:
    """Where rlihf keeps its loopback-only config (one per user)."""
    return Path(tempfile.gettempdir()) / f"rlihf-lsl-{os.getuid()}" / "lsl_api.cfg"


@dataclass(frozen=True)
class LSLConfig:
    path: Path
    loopback: bool
    """True when rlihf's own loopback-only file is in force, False for a file the user named in LSLAPICFG."""


def configure() -> LSLConfig:
    """Point ``LSLAPICFG`` at the loopback-only config, unless the user already named a file there."""
    ours = config_path()
    named = os.environ.get(CONFIG_ENV)
    if named and Path(named) != ours:
        if not Path(named).is_file():
            from rlihf_cli.errors import BadInput

            raise BadInput(f"{CONFIG_ENV} names {named}, which is not a readable LSL config file.")
        return LSLConfig(Path(named), loopback=False)
    if not named and "mne_lsl.lsl" in sys.modules:
        raise RuntimeError("mne_lsl was imported before rlihf set LSLAPICFG: liblsl would run with its network-wide defaults")
    if not ours.is_file() or ours.read_text() != LOOPBACK_CONFIG:
        ours.parent.mkdir(parents=True, exist_ok=True)
        partial = ours.with_suffix(f".{os.getpid()}.partial")
        partial.write_text(LOOPBACK_CONFIG)
        os.replace(partial, ours)
    os.environ[CONFIG_ENV] = str(ours)
    return LSLConfig(ours, loopback=True)


def lsl():
    """``mne_lsl.lsl``, imported only after the config is in place."""
    configure()
    import mne_lsl.lsl

    return mne_lsl.lsl


@dataclass(frozen=True)
class Socket:
    kind: str  # tcp or udp
    local: tuple[str, int]
    remote: tuple[str, int] | None
    status: str


def sockets_of(pid: int) -> list[Socket]:
    """The internet sockets process ``pid`` holds open."""
    import socket

    import psutil

    found = []
    for c in psutil.Process(pid).net_connections(kind="inet"):
        kind = "tcp" if c.type == socket.SOCK_STREAM else "udp"
        found.append(Socket(kind, (c.laddr.ip, c.laddr.port), (c.raddr.ip, c.raddr.port) if c.raddr else None, c.status))
    return found
