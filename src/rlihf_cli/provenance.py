"""What computed an artefact: the rlihf code and the library versions behind each kind.

A key that named only the config would survive an edit of the reward, the observer or an
expert constant, and ``make reproduce`` would reuse policies made by other code. So each
kind declares the rlihf modules its stage computes with and the libraries that compute
it, and the store folds a digest of that code and those versions into the key.

A module's digest hashes its syntax tree without docstrings: comments, docstrings and
formatting do not change keys, a change of code does. Presentation modules (progress
bars, errors, the command line) and the store's own containers belong to no stage.
Code an input artefact ran is already in that input's key (a policy's decoder, say),
so a kind declares only what its own stage runs.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import sys
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

PACKAGE = "rlihf_cli"
SOURCE_ROOT = Path(__file__).resolve().parent  # the installed rlihf_cli package; tests point it at a copy

_SCENE = ("sim.env", "sim.geometry", "sim.metrics", "sim.path", "sim.rewards", "sim.robosuite_quiet", "sim.scene", "sim.state", "migrate")
_SIM = (*_SCENE, "sim.expert", "sim.observer")
_LIVE = ("live.buffer", "live.feedback", "live.lslconfig", "live.markers", "live.online", "live.path", "live.reward")
_ROBOT = ("torch", "stable-baselines3", "gymnasium", "mujoco", "robosuite", "numpy")

# Per kind: the entry module of its stage first, then every rlihf module it computes with.
MODULES: dict[str, tuple[str, ...]] = {
    "epochs": ("eeg.preprocess", "eeg.preprocess_config", "eeg.readers", "eeg.spec", "eeg.synth", "eeg.brainvision", "eeg.montage"),
    # the fold decoder runs online in RLIHF training: its code is in the decoder key, an input of every RLIHF run
    "decoder": ("eeg.decoder", "eeg.decoder_config", "eeg.eegnet", "eeg.fold_decoder", "eeg.lda", "eeg.metrics"),
    "policy": ("rl.train", "rl.train_config", "rl.callbacks", "rl.checkpoint", "rl.demos", "rl.episode_log", "rl.expert_starts",
               "rl.feedback", "rl.reward", "rl.sac_settings", "eeg.streaming", "eeg.leakage", "tables", *_LIVE, *_SIM),
    "evaluation": ("rl.evaluate", "rl.evaluate_config", "sim.rollout", *_SIM),
    "report": ("report.build", "report.figures", "report.results", "report.robust", "report.stats", "report.thesis_numbers",
               "report.verdict", "rl.sac_settings", *_SCENE),
}

# Per kind: the libraries (distribution names) whose version can change what it computes.
LIBRARIES: dict[str, tuple[str, ...]] = {
    "epochs": ("mne", "numpy", "scipy"),
    "decoder": ("torch", "numpy", "scikit-learn"),
    "policy": (*_ROBOT, "pandas", "mne", "mne-lsl"),  # mne: the live path's online preprocessing
    "evaluation": _ROBOT,
    "report": ("numpy", "scipy", "matplotlib", "mujoco", "robosuite"),
}

# Modules that compute nothing of a result: output, errors, the store and its containers.
NOT_COMPUTATION = frozenset({"cli", "__main__", "progress", "errors", "faults", "durable", "store", "artefacts", "provenance"})


@dataclass(frozen=True)
class Provenance:
    """The code digest of a kind's modules and the versions of its libraries."""

    code: str
    modules: dict[str, str]  # module -> digest of its code
    libraries: dict[str, str | None]  # distribution -> installed version (None: not installed)

    def identity(self) -> dict:
        """The part of an artefact's identity that names what computed it."""
        return {"code": self.code, "libraries": self.libraries}


def module_path(module: str, root: Path | None = None) -> Path:
    """The source file of ``module`` (``sim.rewards``, or a package) below ``root``."""
    base = (root or SOURCE_ROOT).joinpath(*module.split("."))
    return base / "__init__.py" if base.is_dir() else base.with_suffix(".py")


class _WithoutDocstrings(ast.NodeTransformer):
    def _strip(self, node):
        self.generic_visit(node)
        first = node.body[0] if node.body else None
        if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
            node.body = node.body[1:] or [ast.Pass()]
        return node

    visit_Module = visit_ClassDef = visit_FunctionDef = visit_AsyncFunctionDef = _strip


_digests: dict[str, str] = {}  # sha256 of a file's bytes -> digest of its code


def source_digest(source: bytes) -> str:
    """sha256 of the syntax tree without docstrings, positions or comments."""
    raw = hashlib.sha256(source).hexdigest()
    if raw not in _digests:
        tree = _WithoutDocstrings().visit(ast.parse(source))
        _digests[raw] = hashlib.sha256(ast.dump(tree, include_attributes=False).encode()).hexdigest()
    return _digests[raw]


def combined_digest(modules: dict[str, str]) -> str:
    """One digest for many modules, independent of their order."""
    lines = "".join(f"{name} {digest}\n" for name, digest in sorted(modules.items()))
    return hashlib.sha256(lines.encode()).hexdigest()


@functools.cache
def library_version(name: str) -> str | None:
    """A distribution's installed version; what a process has imported does not change while it runs."""
    if name == "python":
        return f"{sys.version_info.major}.{sys.version_info.minor}"
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def library_versions(names) -> dict[str, str | None]:
    """Installed versions, read from package metadata (nothing is imported).

    The Python minor version is always among them: it decides the syntax tree the
    code digest hashes, and the interpreter the code runs on.
    """
    return {name: library_version(name) for name in sorted({"python", *names})}


def of_kind(kind: str, root: Path | None = None) -> Provenance | None:
    """What computes an artefact of ``kind`` here and now; None for a kind no stage makes."""
    if kind not in MODULES:
        return None
    modules = {m: source_digest(module_path(m, root).read_bytes()) for m in MODULES[kind]}
    return Provenance(combined_digest(modules), modules, library_versions(LIBRARIES[kind]))


def differences(manifest: dict, root: Path | None = None) -> list[str]:
    """How the code and libraries that made an artefact differ from the installed ones.

    An empty list means the installed code would make the same artefact (or the kind is
    one no stage makes, which cannot be judged).
    """
    now = of_kind(manifest["kind"], root)
    if now is None:
        return []
    if manifest.get("code") is None:
        return ["made before code and libraries were recorded"]
    found = []
    recorded = manifest.get("code_modules") or {}
    if manifest["code"] != now.code:
        changed = sorted(m for m in now.modules.keys() & recorded.keys() if now.modules[m] != recorded[m])
        added, dropped = sorted(now.modules.keys() - recorded.keys()), sorted(recorded.keys() - now.modules.keys())
        found += [f"code of {m} changed" for m in changed]
        found += [f"now also computed by {m}" for m in added] + [f"no longer computed by {m}" for m in dropped]
        if not (changed or added or dropped):
            found.append("code digest differs")
    then = manifest.get("libraries") or {}
    for name in sorted(then.keys() | now.libraries.keys()):
        if then.get(name) != now.libraries.get(name):
            found.append(f"{name} {then.get(name) or 'absent'} -> {now.libraries.get(name) or 'absent'}")
    return found


def imports_of(module: str, root: Path | None = None) -> set[str]:
    """The rlihf modules that ``module`` imports anywhere in its source (also inside functions)."""
    root = root or SOURCE_ROOT
    path = module_path(module, root)
    here = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]  # the package it sits in

    def known(dotted: str) -> str | None:
        parts = dotted.split(".")
        inner = ".".join(parts[1:])
        return inner if parts[0] == PACKAGE and inner and module_path(inner, root).is_file() else None

    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_bytes())):
        if isinstance(node, ast.Import):
            found.update(m for m in (known(a.name) for a in node.names) if m)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: from ..sim import env
                base = ".".join([PACKAGE, *here[: len(here) - node.level + 1], *([node.module] if node.module else [])])
            else:
                base = node.module or ""
            for alias in node.names:  # `from pkg import name` imports pkg.name where that is a module, else pkg
                target = known(f"{base}.{alias.name}") or known(base)
                if target:
                    found.add(target)
    return found


def import_closure(module: str, root: Path | None = None, exclude=NOT_COMPUTATION) -> set[str]:
    """``module`` and every rlihf module it imports, directly or not, without passing through ``exclude``."""
    seen, todo = set(), [module]
    while todo:
        current = todo.pop()
        if current in seen or current in exclude:
            continue
        seen.add(current)
        todo += imports_of(current, root)
    return seen
