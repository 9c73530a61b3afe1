"""Content-hashed artefact store.

An artefact is identified by the sha256 of the canonical JSON of its kind, schema
version, configuration, input keys and (for the kinds a stage makes) the digest of the
code and the versions of the libraries that compute it, so an unchanged stage is never
run twice and a changed one never reuses a stale result. Artefacts are written into a
staging directory, synced to disk and renamed into place, so a reader never sees half
of one, even after a power loss; a per-key ``flock`` makes concurrent requests for the
same artefact compute it once. Removal renames into ``.trash/`` first, so an interrupted
``gc`` leaves whole artefacts or none.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import sys
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any, Callable, Iterator

from rlihf_cli import provenance
from rlihf_cli.durable import delete_tree, fsync_path, fsync_tree
from rlihf_cli.errors import BadInput
from rlihf_cli.faults import crash_point

MANIFEST = "manifest.json"
STAGING = ".staging"
LOCKS = ".locks"
WORK = ".work"
TRASH = ".trash"
RECORDED_PACKAGES = ("rlihf", "torch", "stable-baselines3", "robosuite", "mujoco", "mne", "numpy")
DEFAULT_ROOT = Path("artifacts")


def canonical_json(obj: Any) -> str:
    """JSON with sorted keys and no whitespace: equal objects give equal strings."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False)


def identity_key(identity: dict) -> str:
    """The sha256 hex digest of an artefact's identity: its key."""
    return hashlib.sha256(canonical_json(identity).encode("utf-8")).hexdigest()


def _identity(kind: str, schema_version: int, config: dict, inputs: dict, made_by: provenance.Provenance | None) -> dict:
    identity = {"kind": kind, "schema_version": schema_version, "config": config, "inputs": inputs}
    return identity | made_by.identity() if made_by else identity


def artefact_key(kind: str, schema_version: int, config: dict, inputs: dict[str, str]) -> str:
    """The key of an artefact: for a kind a stage makes, the installed code and libraries are part of it."""
    return identity_key(_identity(kind, schema_version, config, inputs, provenance.of_kind(kind)))


def recorded_identity(manifest: dict) -> dict:
    """The identity a manifest records, from which its key re-derives."""
    identity = {name: manifest[name] for name in ("kind", "schema_version", "config", "inputs")}
    if manifest.get("code") is not None:
        identity |= {"code": manifest["code"], "libraries": manifest.get("libraries")}
    return identity


def read_manifest(path: Path) -> dict:
    """A manifest's content; ValueError (saying why) if it is unreadable, truncated or incomplete."""
    try:
        manifest = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"unreadable manifest ({error})") from None
    if not isinstance(manifest, dict):
        raise ValueError("the manifest is not a JSON object")
    missing = [n for n in ("kind", "key", "schema_version", "config", "inputs", "files", "created_at") if n not in manifest]
    if missing:
        raise ValueError(f"the manifest lacks {', '.join(missing)}")
    return manifest


def sha256_file(path: Path) -> str:
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()  # reads into one reused buffer, GIL released


def package_versions() -> dict[str, str | None]:
    """Installed versions of the packages that shape results (read from metadata, no import)."""
    versions: dict[str, str | None] = {}
    for name in RECORDED_PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def payload_files(directory: Path) -> dict[str, dict[str, Any]]:
    """sha256 and size of every file below ``directory`` except the manifest."""
    files = {}
    for path in sorted(p for p in directory.rglob("*") if p.is_file()):
        rel = path.relative_to(directory).as_posix()
        if rel != MANIFEST:
            files[rel] = {"sha256": sha256_file(path), "size": path.stat().st_size}
    return files


@dataclass
class Collected:
    """What one ``gc`` did."""

    removed: list[Path] = field(default_factory=list)  # moved into the trash and deleted (dry run: would be)
    skipped: list[Path] = field(default_factory=list)  # in use: another process holds its key's lock
    leftover: list[Path] = field(default_factory=list)  # trash an interrupted gc or write left, now emptied


class Store:
    """A directory of artefacts laid out as ``<root>/<kind>/<key>/``."""

    def __init__(self, root: Path | str = DEFAULT_ROOT, warn: bool = True):
        self.root = Path(root)
        self.warn = warn  # say on stderr, once per path, which damaged entries a listing skips
        self.unreadable: dict[Path, str] = {}  # damaged entries the latest listing of their kind skipped, and why
        self._warned: set[Path] = set()

    # -- paths --------------------------------------------------------------
    def artefact_dir(self, kind: str, key: str) -> Path:
        return self.root / kind / key

    def work_dir(self, key: str) -> Path:
        """Scratch space that survives interruption, so a rerun resumes there."""
        return self.root / WORK / key

    # -- locking ------------------------------------------------------------
    @contextmanager
    def lock(self, key: str, on_wait: Callable[[], None] | None = None) -> Iterator[None]:
        """Hold the per-key lock; a second process blocks here until the first is done."""
        lock_dir = self.root / LOCKS
        lock_dir.mkdir(parents=True, exist_ok=True)
        with open(lock_dir / f"{key}.lock", "a+") as fh:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                if on_wait is not None:
                    on_wait()
                fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)

    @contextmanager
    def try_lock(self, key: str) -> Iterator[bool]:
        """Hold the per-key lock if it is free; yields False (holding nothing) if a process has it."""
        lock_dir = self.root / LOCKS
        lock_dir.mkdir(parents=True, exist_ok=True)
        with open(lock_dir / f"{key}.lock", "a+") as fh:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
                held = True
            except BlockingIOError:
                held = False
            try:
                yield held
            finally:
                if held:
                    fcntl.flock(fh, fcntl.LOCK_UN)

    # -- writing ------------------------------------------------------------
    def _complete(self, directory: Path) -> bool:
        try:
            read_manifest(directory / MANIFEST)
            return True
        except ValueError:
            return False

    def to_trash(self, path: Path) -> Path:
        """Rename ``path`` into the store's trash (atomic: it is whole where it was, or gone)."""
        trash = self.root / TRASH
        trash.mkdir(parents=True, exist_ok=True)
        target = trash / f"{path.parent.name}.{path.name}.{uuid.uuid4().hex[:8]}"
        os.rename(path, target)
        fsync_path(trash)
        fsync_path(path.parent)
        return target

    def produce(
        self,
        kind: str,
        schema_version: int,
        config: dict,
        inputs: dict[str, str],
        build: Callable[[Path, Path], dict],
        on_wait: Callable[[], None] | None = None,
        full_config: dict | None = None,
    ) -> tuple[Path, bool]:
        """Return the artefact directory for these inputs and config, building it if absent.

        ``build(staging_dir, work_dir)`` writes the payload into ``staging_dir`` and returns a
        short summary; it may keep resumable partial results in ``work_dir`` (not created
        for it), which is removed once the artefact is stored. ``full_config`` (default:
        ``config``) is recorded in the manifest, also the fields left out of the key.
        Returns ``(directory, reused)``. If ``build`` raises, nothing is stored.
        """
        made_by = provenance.of_kind(kind)
        key = identity_key(_identity(kind, schema_version, config, inputs, made_by))
        final = self.artefact_dir(kind, key)
        if self._complete(final):
            return final, True
        with self.lock(key, on_wait):
            if self._complete(final):  # another process built it while we waited
                return final, True
            staging = self.root / STAGING / f"{key}.{os.getpid()}.{uuid.uuid4().hex[:8]}"
            staging.mkdir(parents=True)
            try:
                started = time.perf_counter()
                summary = build(staging, self.work_dir(key))
                manifest = {
                    "kind": kind,
                    "key": key,
                    "schema_version": schema_version,
                    "config": config,
                    "full_config": config if full_config is None else full_config,
                    "inputs": inputs,
                    "code": made_by.code if made_by else None,
                    "code_modules": made_by.modules if made_by else None,
                    "libraries": made_by.libraries if made_by else None,
                    "files": payload_files(staging),
                    "versions": package_versions(),
                    "wall_time_s": round(time.perf_counter() - started, 3),
                    "created_at": datetime.now(timezone.utc).isoformat(timespec="microseconds"),
                    "summary": summary,
                }
                (staging / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
                fsync_tree(staging)
                if not final.parent.is_dir():
                    final.parent.mkdir(parents=True, exist_ok=True)
                    fsync_path(self.root)
                debris = self.to_trash(final) if final.exists() or final.is_symlink() else None  # no readable manifest: no artefact
                crash_point("store:before-rename")
                os.rename(staging, final)
                fsync_path(final.parent)
                fsync_path(staging.parent)
            except BaseException:
                delete_tree(staging)
                raise
            if debris is not None:
                delete_tree(debris)
            if self.work_dir(key).exists():
                delete_tree(self.to_trash(self.work_dir(key)))
        return final, False

    # -- reading ------------------------------------------------------------
    def kinds(self) -> list[str]:
        if not self.root.is_dir():
            return []
        return sorted(p.name for p in self.root.iterdir() if p.is_dir() and not p.name.startswith("."))

    def _skip(self, path: Path, reason: str) -> None:
        if self.warn and path not in self._warned:
            sys.stderr.write(f"warning: skipping {path}: {reason}\n")
            sys.stderr.flush()
            self._warned.add(path)
        self.unreadable[path] = reason

    def manifests(self, kind: str | None = None) -> list[dict]:
        """Every complete artefact's manifest, oldest first; damaged entries are skipped and noted."""
        found = []
        scanned = [kind] if kind else self.kinds()
        self.unreadable = {p: why for p, why in self.unreadable.items() if p.relative_to(self.root).parts[0] not in scanned}
        for k in scanned:
            kind_dir = self.root / k
            if not kind_dir.is_dir():
                continue
            for directory in sorted(kind_dir.iterdir()):
                if not directory.is_dir():
                    continue
                if not (directory / MANIFEST).exists():
                    self._skip(directory, f"no {MANIFEST} (debris of an interrupted write or gc; `rlihf gc` removes it)")
                    continue
                try:
                    found.append(read_manifest(directory / MANIFEST))
                except ValueError as error:
                    self._skip(directory / MANIFEST, str(error))
        return sorted(found, key=lambda m: m["created_at"])

    def find(self, prefix: str, kind: str | None = None) -> dict:
        """The manifest whose key starts with ``prefix`` (like a git revision)."""
        prefix = prefix.strip().lower()
        if not prefix:
            raise BadInput("the artefact key is empty; give a key or a unique prefix of one.")
        matches = [m for m in self.manifests(kind) if m["key"].startswith(prefix)]
        what = f"{kind} artefact" if kind else "artefact"
        if not matches:
            raise BadInput(f"no {what} in store '{self.root}' has a key starting with '{prefix}'.")
        if len(matches) > 1:
            raise BadInput(f"key prefix '{prefix}' is ambiguous: it matches {len(matches)} artefacts in store '{self.root}'; give more characters.")
        return matches[0]

    def newest(self, kind: str, where: Callable[[dict], bool] | None = None) -> dict | None:
        """The most recent manifest of ``kind`` that satisfies ``where`` (on the manifest)."""
        candidates = [m for m in self.manifests(kind) if where is None or where(m)]
        return candidates[-1] if candidates else None

    def directory_of(self, manifest: dict) -> Path:
        return self.artefact_dir(manifest["kind"], manifest["key"])

    # -- checking and cleaning ----------------------------------------------
    def verify(self, manifest: dict) -> list[str]:
        """Problems found by re-deriving the key and re-hashing the payload: an empty list means intact."""
        directory = self.directory_of(manifest)
        problems = []
        derived = identity_key(recorded_identity(manifest))
        if derived != manifest["key"]:
            problems.append(
                f"{directory / MANIFEST}: key {manifest['key'][:12]} does not re-derive from the recorded kind, schema version, "
                f"config, inputs, code and libraries (they give {derived[:12]})"
            )
        modules = manifest.get("code_modules")
        if manifest.get("code") is not None and modules is not None and provenance.combined_digest(modules) != manifest["code"]:
            problems.append(f"{directory / MANIFEST}: the code digest does not match the recorded per-module digests")
        recorded = manifest["files"]
        actual = {p.relative_to(directory).as_posix() for p in directory.rglob("*") if p.is_file()}
        for rel, meta in sorted(recorded.items()):
            path = directory / rel
            if not path.is_file():
                problems.append(f"{path}: missing")
            elif path.stat().st_size != meta["size"]:
                problems.append(f"{path}: size {path.stat().st_size} bytes, manifest says {meta['size']}")
            elif sha256_file(path) != meta["sha256"]:
                problems.append(f"{path}: sha256 does not match the manifest")
        for rel in sorted(actual - set(recorded) - {MANIFEST}):
            problems.append(f"{directory / rel}: not listed in the manifest")
        return problems

    def _unneeded(self, keep_latest: int, kind: str | None) -> list[dict]:
        """All but the newest ``keep_latest`` artefacts of each kind, less every input (transitively) of one kept."""
        everything = self.manifests()
        doomed: dict[str, dict] = {}
        for k in [kind] if kind else self.kinds():
            of_kind = [m for m in everything if m["kind"] == k]
            doomed |= {m["key"]: m for m in of_kind[: max(0, len(of_kind) - keep_latest)]}
        kept = [m for m in everything if m["key"] not in doomed]
        while kept:
            for value in kept.pop()["inputs"].values():
                for key in value if isinstance(value, list) else [value]:
                    if key in doomed:
                        kept.append(doomed.pop(key))
        return sorted(doomed.values(), key=lambda m: m["created_at"])

    def gc(self, keep_latest: int | None = None, kind: str | None = None, work: bool = False, dry_run: bool = False) -> Collected:
        """Remove staging debris of dead writers, and optionally old artefacts and stale work.

        With ``keep_latest=N`` only the N newest artefacts of each kind (or of ``kind``) are
        kept, and the inputs of every kept one. With ``work=True`` unfinished resumable work
        is removed too. Each entry is removed under its key's lock, taken without waiting (a
        key in use is skipped), by a rename into the trash, which is emptied last; so an
        interrupted gc leaves every artefact whole or gone, and the next gc finishes the job.
        Artefact directories without a manifest (debris) are removed too.
        """
        trash = self.root / TRASH
        done = Collected(leftover=sorted(trash.iterdir()) if trash.is_dir() and not dry_run else [])
        candidates: list[tuple[str, Path]] = []  # (key whose lock guards it, path)
        if (self.root / STAGING).is_dir():
            candidates += [(p.name.split(".")[0], p) for p in sorted((self.root / STAGING).iterdir())]
        for k in self.kinds():
            candidates += [(p.name, p) for p in sorted((self.root / k).iterdir()) if p.is_dir() and not (p / MANIFEST).exists()]
        if work and (self.root / WORK).is_dir():
            candidates += [(p.name, p) for p in sorted((self.root / WORK).iterdir())]
        if keep_latest is not None:
            candidates += [(m["key"], self.directory_of(m)) for m in self._unneeded(keep_latest, kind)]
        for key, path in candidates:
            with self.try_lock(key) as held:
                if not held:
                    done.skipped.append(path)
                    continue
                if dry_run:
                    done.removed.append(path)
                    continue
                if not (path.exists() or path.is_symlink()):  # another gc took it meanwhile
                    continue
                crash_point("gc:locked")
                self.to_trash(path)
                crash_point("gc:after-rename")
                done.removed.append(path)
        if not dry_run and trash.is_dir():
            for entry in sorted(trash.iterdir()):
                delete_tree(entry, "gc:deleting")
        return done
