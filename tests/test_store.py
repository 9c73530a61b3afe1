"""The content-hashed store: keys, atomic writes, locking, verification, resolution, gc."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from rlihf_cli import provenance
from rlihf_cli.errors import BadInput
from rlihf_cli.store import MANIFEST, RECORDED_PACKAGES, Store, artefact_key


def write_payload(text: str):
    def build(staging: Path, work: Path) -> dict:
        (staging / "payload.txt").write_text(text)
        (staging / "sub").mkdir()
        (staging / "sub" / "more.bin").write_bytes(b"\x00\x01\x02" * 10)
        return {"items": 3}

    return build


def test_key_is_sha256_of_canonical_json():
    config = {"b": 2, "a": [1.5, "x"], "nested": {"z": None, "y": True}}
    expected = hashlib.sha256(
        b'{"config":{"a":[1.5,"x"],"b":2,"nested":{"y":true,"z":null}},"inputs":{"raw":"abc"},"kind":"thing","schema_version":1}'
    ).hexdigest()
    assert artefact_key("thing", 1, config, {"raw": "abc"}) == expected  # a kind no stage makes: no code in its key
    reordered = {"nested": {"y": True, "z": None}, "a": [1.5, "x"], "b": 2}
    assert artefact_key("thing", 1, reordered, {"raw": "abc"}) == expected


def test_key_of_a_stage_kind_names_its_code_and_libraries():
    made_by = provenance.of_kind("epochs")
    assert len(made_by.code) == 64 and set(made_by.modules) == set(provenance.MODULES["epochs"])
    assert made_by.libraries["mne"] is not None and "torch" not in made_by.libraries
    identity = {"kind": "epochs", "schema_version": 1, "config": {"l_freq": 1.0}, "inputs": {"raw": "abc"},
                "code": made_by.code, "libraries": made_by.libraries}
    expected = hashlib.sha256(json.dumps(identity, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
    assert artefact_key("epochs", 1, {"l_freq": 1.0}, {"raw": "abc"}) == expected


def test_changed_config_input_kind_or_schema_changes_key():
    base = artefact_key("epochs", 1, {"l_freq": 1.0}, {"raw": "abc"})
    assert artefact_key("epochs", 1, {"l_freq": 2.0}, {"raw": "abc"}) != base
    assert artefact_key("epochs", 1, {"l_freq": 1.0}, {"raw": "abd"}) != base
    assert artefact_key("decoder", 1, {"l_freq": 1.0}, {"raw": "abc"}) != base
    assert artefact_key("epochs", 2, {"l_freq": 1.0}, {"raw": "abc"}) != base


def test_produce_writes_manifest_and_reuses(tmp_path):
    store = Store(tmp_path / "store")
    calls = []

    def build(staging, work):
        calls.append(1)
        return write_payload("hello")(staging, work)

    directory, reused = store.produce("thing", 1, {"x": 1}, {"raw": "r"}, build)
    assert not reused and calls == [1]
    key = artefact_key("thing", 1, {"x": 1}, {"raw": "r"})
    assert directory == tmp_path / "store" / "thing" / key
    manifest = json.loads((directory / MANIFEST).read_text())
    assert manifest["key"] == key and manifest["kind"] == "thing" and manifest["schema_version"] == 1
    assert manifest["config"] == {"x": 1} and manifest["inputs"] == {"raw": "r"}
    assert manifest["full_config"] == {"x": 1}  # by default the key's config
    assert manifest["code"] is None and manifest["libraries"] is None  # a kind no stage makes
    assert manifest["summary"] == {"items": 3}
    assert set(manifest["files"]) == {"payload.txt", "sub/more.bin"}
    assert manifest["files"]["payload.txt"] == {"sha256": hashlib.sha256(b"hello").hexdigest(), "size": 5}
    assert set(manifest["versions"]) == set(RECORDED_PACKAGES)
    assert manifest["versions"]["numpy"] is not None
    assert manifest["wall_time_s"] >= 0 and manifest["created_at"].endswith("+00:00")

    again, reused = store.produce("thing", 1, {"x": 1}, {"raw": "r"}, build)
    assert reused and again == directory and calls == [1]
    assert not list((tmp_path / "store" / ".staging").iterdir())


def test_failed_build_leaves_nothing(tmp_path):
    store = Store(tmp_path / "store")

    def build(staging, work):
        (staging / "half.txt").write_text("partial")
        raise BadInput("bad file x.")

    with pytest.raises(BadInput):
        store.produce("thing", 1, {}, {}, build)
    assert store.manifests() == []
    assert not (tmp_path / "store" / "thing").exists()
    assert not list((tmp_path / "store" / ".staging").iterdir())


WRITER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from rlihf_cli.store import Store

    root, marker, count_file, sleep = sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3]), float(sys.argv[4])

    def build(staging, work):
        with open(count_file, "a") as fh:
            fh.write("computed\\n")
        (staging / "part.txt").write_text("first half")
        marker.write_text("ready")
        time.sleep(sleep)
        (staging / "rest.txt").write_text("second half")
        return {}

    directory, reused = Store(root).produce("thing", 1, {"x": 1}, {}, build)
    print(directory.name, reused)
    """
)


def _spawn(tmp_path: Path, name: str, sleep: float) -> subprocess.Popen:
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    return subprocess.Popen(
        [sys.executable, str(script), str(tmp_path / "store"), str(tmp_path / f"{name}.ready"), str(tmp_path / "count.txt"), str(sleep)],
        stdout=subprocess.PIPE,
        text=True,
    )


def _wait_for(path: Path, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert time.monotonic() < deadline, f"{path} never appeared"
        time.sleep(0.02)


def test_killed_writer_leaves_no_artefact_and_gc_cleans(tmp_path):
    proc = _spawn(tmp_path, "a", sleep=60)
    _wait_for(tmp_path / "a.ready")
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    store = Store(tmp_path / "store")
    assert store.manifests() == []
    debris = list((tmp_path / "store" / ".staging").iterdir())
    assert len(debris) == 1 and (debris[0] / "part.txt").exists()
    assert store.gc().removed == debris
    assert not debris[0].exists() and not list((tmp_path / "store" / ".trash").iterdir())
    # and the next writer computes it cleanly
    done = _spawn(tmp_path, "b", sleep=0)
    out, _ = done.communicate(timeout=60)
    assert out.split()[1] == "False" and len(store.manifests()) == 1


def test_gc_spares_staging_of_a_live_writer(tmp_path):
    proc = _spawn(tmp_path, "a", sleep=60)
    try:
        _wait_for(tmp_path / "a.ready")
        store = Store(tmp_path / "store")
        staging = list((tmp_path / "store" / ".staging").iterdir())
        done = store.gc(keep_latest=0, work=True)
        assert done.removed == [] and done.skipped == staging
        assert list((tmp_path / "store" / ".staging").iterdir()) == staging and (staging[0] / "part.txt").exists()
    finally:
        proc.kill()
        proc.wait()


def test_two_processes_compute_once(tmp_path):
    first = _spawn(tmp_path, "a", sleep=1.5)
    _wait_for(tmp_path / "a.ready")
    second = _spawn(tmp_path, "b", sleep=0)
    out_a, _ = first.communicate(timeout=60)
    out_b, _ = second.communicate(timeout=60)
    key_a, reused_a = out_a.split()
    key_b, reused_b = out_b.split()
    assert key_a == key_b
    assert (reused_a, reused_b) == ("False", "True")
    assert (tmp_path / "count.txt").read_text().count("computed") == 1
    assert not (tmp_path / "b.ready").exists()


def test_verify_catches_flipped_byte(tmp_path, cli):
    store = Store(tmp_path / "store")
    directory, _ = store.produce("thing", 1, {}, {}, write_payload("payload bytes"))
    manifest = store.manifests()[0]
    assert store.verify(manifest) == []
    code, _, err = cli("verify", "--store", tmp_path / "store")
    assert code == 0 and "1 intact, 0 damaged" in err

    target = directory / "sub" / "more.bin"
    data = bytearray(target.read_bytes())
    data[4] ^= 0x01
    target.write_bytes(bytes(data))
    problems = store.verify(manifest)
    assert len(problems) == 1 and "more.bin" in problems[0] and "sha256" in problems[0]
    code, _, err = cli("verify", manifest["key"][:8], "--store", tmp_path / "store")
    assert code == 1 and "more.bin" in err

    target.unlink()
    assert "missing" in store.verify(manifest)[0]


def test_find_by_prefix_and_newest_matching(tmp_path):
    store = Store(tmp_path / "store")
    keys = []
    for x in range(17):  # 17 keys over 16 hex digits: some first digit is shared (pigeonhole)
        directory, _ = store.produce("thing", 1, {"x": x, "even": x % 2 == 0}, {}, write_payload(str(x)))
        keys.append(directory.name)
    assert store.find(keys[3][:10])["key"] == keys[3]
    assert store.find(keys[3].upper())["key"] == keys[3]
    with pytest.raises(BadInput, match="no artefact"):
        store.find("zzzz")
    shared = next(d for d in "0123456789abcdef" if sum(k.startswith(d) for k in keys) >= 2)
    with pytest.raises(BadInput, match="ambiguous"):
        store.find(shared)
    assert store.newest("thing")["key"] == keys[-1]
    assert store.newest("thing", lambda m: m["config"]["even"])["key"] == keys[16]
    assert store.newest("thing", lambda m: m["config"]["x"] == 5)["key"] == keys[5]
    assert store.newest("other") is None


def test_gc_keep_latest(tmp_path):
    store = Store(tmp_path / "store")
    for x in range(4):
        store.produce("thing", 1, {"x": x}, {}, write_payload(str(x)))
    store.produce("other", 1, {}, {}, write_payload("o"))
    newest_two = [m["key"] for m in store.manifests("thing")[-2:]]
    assert len(store.gc(keep_latest=2, kind="thing", dry_run=True).removed) == 2
    assert len(store.manifests("thing")) == 4
    removed = store.gc(keep_latest=2, kind="thing").removed
    assert len(removed) == 2
    assert [m["key"] for m in store.manifests("thing")] == newest_two
    assert len(store.manifests("other")) == 1


def test_replace_atomically_keeps_the_old_file_when_the_write_fails(tmp_path):
    from rlihf_cli.durable import replace_atomically

    target = tmp_path / "result.json"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with replace_atomically(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed mid-write")
    assert target.read_text() == "old" and list(tmp_path.iterdir()) == [target]
    with replace_atomically(target) as tmp:
        tmp.write_text("new")
    assert target.read_text() == "new" and list(tmp_path.iterdir()) == [target]


# -- durability, gc and damaged entries ------------------------------------------------------


def _assert_consistent(root: Path) -> None:
    """Every entry under a kind directory is a whole artefact: a readable manifest and its intact payload."""
    store = Store(root, warn=False)
    for kind in store.kinds():
        for entry in (root / kind).iterdir():
            assert (entry / MANIFEST).is_file(), f"{entry} has no manifest"
    for manifest in store.manifests():
        assert store.verify(manifest) == [], manifest["key"]
    assert store.unreadable == {}


def _three_things(root: Path) -> list[str]:
    store = Store(root)
    return [store.produce("thing", 1, {"x": x}, {}, write_payload(f"payload {x}"))[0].name for x in range(3)]


@pytest.mark.parametrize("point", ["gc:locked", "gc:after-rename", "gc:after-rename#2", "gc:deleting#4"])
def test_gc_killed_anywhere_leaves_whole_artefacts_and_a_rerun_finishes(tmp_path, point):
    root = tmp_path / "store"
    _three_things(root)
    (root / ".staging" / "deadbeef.1.0").mkdir()
    env = {**os.environ, "RLIHF_CRASH_AT": point}
    done = subprocess.run([sys.executable, "-m", "rlihf_cli", "gc", "--keep-latest", "0", "--store", str(root)],
                          env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == -signal.SIGKILL, done.stderr
    _assert_consistent(root)
    left = len(Store(root).manifests())
    assert left >= 1 if point != "gc:deleting#4" else left == 0  # killed before the last artefact went
    rerun = Store(root).gc(keep_latest=0)
    assert len([p for p in rerun.removed if p.parent.name == "thing"]) == left
    assert Store(root).manifests() == [] and not list((root / ".trash").iterdir()) and not list((root / ".staging").iterdir())
    if point != "gc:locked":
        assert rerun.leftover  # what the killed gc had moved into the trash


def test_gc_keeps_the_inputs_of_kept_artefacts_transitively(tmp_path):
    store = Store(tmp_path / "store")

    def make(kind, x, inputs):
        return store.produce(kind, 1, {"x": x}, inputs, write_payload(kind + str(x)))[0].name

    a0, a1, a2 = make("a", 0, {}), make("a", 1, {}), make("a", 2, {})
    b1 = make("b", 1, {"a": a1})
    make("b", 2, {"a": a2})
    c1 = make("c", 1, {"b": b1})  # the only c, so kept: it keeps b1, which keeps a1
    removed = store.gc(keep_latest=1).removed
    assert removed == [store.artefact_dir("a", a0)]
    assert {m["key"] for m in store.manifests()} >= {a1, b1, c1}
    assert store.gc(keep_latest=1, kind="a").removed == []  # a1 is still an input of b1


def test_gc_skips_an_artefact_whose_key_is_locked(tmp_path):
    store = Store(tmp_path / "store")
    keys = _three_things(tmp_path / "store")
    with store.lock(keys[0]):  # another open file description: flock conflicts as between processes
        done = store.gc(keep_latest=0)
    assert done.skipped == [store.artefact_dir("thing", keys[0])]
    assert [m["key"] for m in store.manifests()] == [keys[0]]
    _assert_consistent(tmp_path / "store")


def test_gc_work_spares_the_work_of_a_resuming_run(tmp_path, cli):
    store = Store(tmp_path / "store")
    running, stale = store.work_dir("a" * 64), store.work_dir("b" * 64)
    for work in (running, stale):
        (work / "checkpoints").mkdir(parents=True)
        (work / "checkpoints" / "step_0000010.zip").write_bytes(b"zip")
    with store.lock("a" * 64):  # as a resuming `rlihf train` holds it while it builds
        code, _, err = cli("gc", "--work", "--store", tmp_path / "store")
    assert code == 0 and f"skipped {running}" in err and f"removed {stale}" in err
    assert (running / "checkpoints" / "step_0000010.zip").exists() and not stale.exists()
    code, _, err = cli("gc", "--work", "--store", tmp_path / "store")
    assert code == 0 and not running.exists()


def test_produce_replaces_a_directory_without_manifest(tmp_path):
    store = Store(tmp_path / "store")
    key = artefact_key("thing", 1, {"x": 1}, {})
    debris = store.artefact_dir("thing", key)
    (debris / "sub").mkdir(parents=True)
    (debris / "sub" / "more.bin").write_bytes(b"half")  # what an rmtree cut short leaves
    directory, reused = store.produce("thing", 1, {"x": 1}, {}, write_payload("whole"))
    assert directory == debris and not reused
    assert (directory / "payload.txt").read_text() == "whole" and store.verify(store.manifests()[0]) == []
    assert not list((tmp_path / "store" / ".trash").iterdir())


def test_gc_removes_a_directory_without_manifest(tmp_path, capsys):
    store = Store(tmp_path / "store")
    _three_things(tmp_path / "store")
    debris = store.artefact_dir("thing", "f" * 64)
    debris.mkdir()
    (debris / "payload.txt").write_text("orphan")
    assert len(store.manifests()) == 3 and str(debris) in capsys.readouterr().err  # skipped, with a warning
    assert store.gc().removed == [debris]
    _assert_consistent(tmp_path / "store")


def test_a_corrupt_manifest_is_skipped_with_a_warning_and_verify_reports_it(tmp_path, cli):
    root = tmp_path / "store"
    keys = _three_things(root)
    corrupt = Store(root).artefact_dir("thing", keys[1]) / MANIFEST
    corrupt.write_text(corrupt.read_text()[:40])  # truncated
    code, out, err = cli("ls", "--store", root)
    assert code == 0 and keys[0][:12] in out and keys[1][:12] not in out and str(corrupt) in err
    code, out, err = cli("show", keys[2][:10], "--store", root)
    assert code == 0 and json.loads(out)["key"] == keys[2] and str(corrupt) in err
    code, _, err = cli("verify", "--store", root)
    assert code == 1 and f"damaged: {corrupt}" in err and "2 intact, 1 damaged" in err
    code, _, err = cli("verify", keys[1][:10], "--store", root)
    assert code == 1 and str(corrupt) in err
    code, _, _ = cli("verify", keys[0][:10], "--store", root)
    assert code == 0
    code, _, err = cli("gc", "--keep-latest", "5", "--store", root)
    assert code == 0 and "removed 0 item(s)" in err and corrupt.exists()  # damage is reported, not deleted
    directory, reused = Store(root).produce("thing", 1, {"x": 1}, {}, write_payload("payload 1"))
    assert not reused and directory.name == keys[1]  # rebuilt over the damaged one
    code, _, err = cli("verify", "--store", root)
    assert code == 0 and "3 intact, 0 damaged" in err


def test_verify_rederives_the_key_from_the_manifest(tmp_path, cli):
    store = Store(tmp_path / "store")
    directory, _ = store.produce("policy", 1, {"seed": 0}, {}, write_payload("p"))
    assert store.verify(store.manifests()[0]) == []
    path = directory / MANIFEST
    manifest = json.loads(path.read_text())
    path.write_text(json.dumps(manifest | {"config": {"seed": 1}}))  # a config the artefact was not made with
    problems = store.verify(store.manifests()[0])
    assert len(problems) == 1 and "does not re-derive" in problems[0]
    path.write_text(json.dumps(manifest | {"libraries": manifest["libraries"] | {"torch": "0.1"}}))
    assert "does not re-derive" in store.verify(store.manifests()[0])[0]
    code, _, err = cli("verify", "--store", tmp_path / "store")
    assert code == 1 and "does not re-derive" in err


def _record_fsyncs(monkeypatch) -> list[str]:
    synced = []
    real = os.fsync

    def fsync(fd):
        synced.append(os.readlink(f"/proc/self/fd/{fd}"))
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    return synced


def test_produce_syncs_payload_manifest_and_directories(tmp_path, monkeypatch):
    synced = _record_fsyncs(monkeypatch)
    store = Store(tmp_path / "store")
    directory, _ = store.produce("thing", 1, {}, {}, write_payload("durable"))
    staging_root = tmp_path / "store" / ".staging"
    staged = {Path(p).relative_to(staging_root).parts[1:] for p in synced if Path(p).is_relative_to(staging_root) and Path(p) != staging_root}
    # before the rename: every payload file, the manifest, the subdirectory and the staging directory itself
    assert {("payload.txt",), ("sub", "more.bin"), (MANIFEST,), ("sub",), ()} <= staged
    assert str(tmp_path / "store" / "thing") in synced  # the kind directory, after the rename


def test_replace_atomically_syncs_the_file_and_its_directory(tmp_path, monkeypatch):
    from rlihf_cli.durable import replace_atomically

    synced = _record_fsyncs(monkeypatch)
    target = tmp_path / "result.json"
    with replace_atomically(target) as tmp:
        tmp.write_text("new")
    assert synced == [str(tmp), str(tmp_path)]
