"""Reliability table: crashes injected at named points of each stage (a real SIGKILL), bad inputs,
and identical commands run at once; for each, whether nothing finished was lost and the rerun
gave the uninterrupted result.

Every case runs the real `rlihf` command in a fresh interpreter on tiny inputs, in its own
store; "rerun equal" compares the artefact key and its results (payload sha256, or for a
policy the episode log, replay buffer and weights digests, since SB3's zips carry write times).
Writes ``benchmarks/results/reliability.json`` and prints the table (Markdown).

    .venv/bin/python benchmarks/reliability.py
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "src"))

import result_files  # noqa: E402  (benchmarks/result_files.py, beside this script)

TRAIN = ["train", "--reward", "sparse", "--steps", "240", "--eval-every", "70", "--horizon", "50", "--learning-starts", "20",
         "--batch-size", "16", "--net-arch", "16,16", "--expert-starts", "0.5", "--demos", "1"]
DECODER = ["pretrain-decoder", "--max-epochs", "1", "--patience", "1", "--threads", "1", "--folds-parallel", "1"]


def rlihf(args: list[str], store: Path, crash_at: str | None = None, wait: bool = True):
    """``rlihf ARGS --store STORE`` (quiet where the command has --quiet) in a fresh interpreter."""
    env = {k: v for k, v in os.environ.items() if k != "RLIHF_CRASH_AT"}
    if crash_at:
        env["RLIHF_CRASH_AT"] = crash_at
    quiet = [] if args[0] in ("gc", "show", "ls", "verify") else ["--quiet"]
    command = [sys.executable, "-c", "from rlihf_cli.cli import main; main()", *map(str, args), "--store", str(store), *quiet]
    if not wait:
        return subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return subprocess.run(command, env=env, capture_output=True, text=True, timeout=900)


def manifests(store: Path, kind: str) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(store.glob(f"{kind}/*/manifest.json"))]


def result_of(store: Path, kind: str) -> tuple:
    """What two runs must agree on: the key and the results."""
    (manifest,) = manifests(store, kind)
    if kind == "policy":
        s = manifest["summary"]
        episodes = (store / "policy" / manifest["key"] / "episodes.csv").read_bytes()
        return manifest["key"], episodes, s["replay_buffer_sha256"], s["weights_sha256"]
    return manifest["key"], sorted((name, f["sha256"]) for name, f in manifest["files"].items())


def consistent(store: Path) -> bool:
    """No manifest without its payload, no artefact directory without a manifest."""
    for kind_dir in (p for p in store.iterdir() if p.is_dir() and not p.name.startswith(".")):
        for directory in kind_dir.iterdir():
            manifest = directory / "manifest.json"
            if not manifest.is_file():
                return False
            files = json.loads(manifest.read_text())["files"]
            if any(not (directory / name).is_file() for name in files):
                return False
    return True


def main() -> None:
    root = Path(tempfile.mkdtemp(prefix="rlihf-reliability-"))
    rows: list[dict] = []
    started = time.perf_counter()
    try:
        raw = root / "raw"
        subprocess.run([sys.executable, "-c", "from rlihf_cli.cli import main; main()", "synth-eeg", str(raw), "--subjects", "3",
                        "--minutes", "1", "--quiet"], check=True, capture_output=True)
        base = root / "base"
        assert rlihf(["preprocess", raw], base).returncode == 0
        assert rlihf(DECODER, base).returncode == 0
        assert rlihf(TRAIN, base).returncode == 0
        reference = {kind: result_of(base, kind) for kind in ("epochs", "decoder", "policy")}

        def crash_case(stage: str, point: str, args: list[str], kind: str, seed_store: Path | None, lost_check) -> None:
            store = root / f"{stage}-{point}".replace(":", "_").replace("#", "_")
            if seed_store is not None:
                shutil.copytree(seed_store, store)
            killed = rlihf(args, store, crash_at=point)
            was_killed = killed.returncode == -signal.SIGKILL
            nothing_stored = not manifests(store, kind)
            before = lost_check(store, None)
            rerun = rlihf(args, store)
            equal = rerun.returncode == 0 and result_of(store, kind) == reference[kind]
            rows.append({"case": f"{stage}: SIGKILL at {point}", "killed": was_killed and nothing_stored,
                         "nothing lost": lost_check(store, before), "rerun equal": equal, "store consistent": consistent(store)})

        def parts_kept(store: Path, before):
            """Finished parts in the work directory survive the kill and are reused (same bytes, same mtime)."""
            parts = {p.name: p.stat().st_mtime_ns for p in store.glob(".work/*/sub-*")}
            if before is None:
                return parts
            return bool(before) and not list(store.glob(".work/*"))  # the rerun consumed them and finished

        def policy_resumed(store: Path, before):
            if before is None:
                return None
            summary = manifests(store, "policy")[0]["summary"]
            return bool(summary["resumed_from"])

        def nothing(store: Path, before):
            return True if before is not None else None

        epochs_only = root / "epochs-only"
        shutil.copytree(base, epochs_only, ignore=shutil.ignore_patterns("decoder", "policy"))
        crash_case("preprocess", "preprocess:subject-done#2", ["preprocess", raw], "epochs", None, parts_kept)
        crash_case("store", "store:before-rename", ["preprocess", raw], "epochs", None, nothing)
        crash_case("pretrain-decoder", "decoder:fold-done#2", DECODER, "decoder", epochs_only, parts_kept)
        for point in ("train:step#100", "checkpoint:buffer-written#2", "checkpoint:before-pointer#2", "checkpoint:after-pointer",
                      "train:finished"):
            crash_case("train", point, TRAIN, "policy", None, policy_resumed)

        for point in ("gc:locked", "gc:after-rename", "gc:deleting#3"):
            store = root / f"gc-{point}".replace(":", "_").replace("#", "_")
            shutil.copytree(base, store)
            (store / ".staging" / "deadbeef.1.abcd").mkdir(parents=True)  # debris of a dead writer
            (store / ".staging" / "deadbeef.1.abcd" / "half.bin").write_bytes(b"x" * 100)
            killed = rlihf(["gc", "--keep-latest", "0", "--kind", "policy"], store, crash_at=point)
            middle = consistent(store)
            rerun = rlihf(["gc", "--keep-latest", "0", "--kind", "policy"], store)
            kept = result_of(store, "epochs") == reference["epochs"] and result_of(store, "decoder") == reference["decoder"]
            rows.append({"case": f"gc: SIGKILL at {point}", "killed": killed.returncode == -signal.SIGKILL,
                         "nothing lost": kept, "rerun equal": rerun.returncode == 0 and not manifests(store, "policy")
                         and not any((store / ".trash").glob("*")), "store consistent": middle and consistent(store)})

        store = root / "concurrent"
        both = [rlihf(TRAIN, store, wait=False) for _ in range(2)]
        outputs = [p.communicate(timeout=900) for p in both]
        keys = {out.strip() for out, _ in outputs}
        rows.append({"case": "two identical `rlihf train` at once", "killed": None,
                     "nothing lost": all(p.returncode == 0 for p in both) and len(keys) == 1,
                     "rerun equal": result_of(store, "policy") == reference["policy"], "store consistent": consistent(store)})

        bad = [
            (["preprocess", root / "missing"], "a missing raw directory"),
            (["train", "--reward", "rlihf"], "rlihf without --subject"),
            (["train", "--reward", "rlihf", "--subject", "2", "--w-hf", "2.5"], "a w_hf that pays for never finishing"),
            (["train", "--reward", "dense", "--steps", "50"], "fewer steps than --eval-every"),
            (["evaluate", "--rollouts", "0"], "--rollouts 0"),
            (["show", "zzzz"], "an unknown key"),
        ]
        for args, what in bad:
            store = root / "bad"
            shutil.copytree(base, store, dirs_exist_ok=True)
            before = sorted(p.relative_to(store) for p in store.rglob("*") if ".locks" not in p.parts)
            done = rlihf(args, store)
            after = sorted(p.relative_to(store) for p in store.rglob("*") if ".locks" not in p.parts)
            rows.append({"case": f"bad input: {what}", "killed": None, "nothing lost": done.returncode == 2 and after == before,
                         "rerun equal": None, "store consistent": consistent(store)})
    finally:
        shutil.rmtree(root, ignore_errors=True)

    def mark(value) -> str:
        return "-" if value is None else ("yes" if value else "NO")

    lines = ["| case | killed, nothing stored | nothing lost | rerun equal | store consistent |", "|---|---|---|---|---|"]
    lines += [f"| {r['case']} | {mark(r['killed'])} | {mark(r['nothing lost'])} | {mark(r['rerun equal'])} | {mark(r['store consistent'])} |"
              for r in rows]
    print("\n".join(lines))
    out = result_files.save("reliability", {"rows": rows, "wall_time_s": round(time.perf_counter() - started, 1)})
    print(f"\n{len(rows)} cases; results in {out}", file=sys.stderr)
    if any(v is False for r in rows for v in r.values()):
        sys.exit(1)


if __name__ == "__main__":
    main()
