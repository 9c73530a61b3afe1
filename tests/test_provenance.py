"""Keys follow the code and libraries that compute each kind, and nothing else."""

from __future__ import annotations

import json
import shutil

import pytest

from rlihf_cli import provenance
from rlihf_cli.store import MANIFEST, Store, artefact_key

KINDS = tuple(provenance.MODULES)


def test_declared_modules_cover_each_stages_import_closure():
    for kind, declared in provenance.MODULES.items():
        closure = provenance.import_closure(declared[0])
        missing = closure - set(declared)
        assert not missing, f"{kind}: {declared[0]} imports {sorted(missing)}; declare them in provenance.MODULES['{kind}']"
        assert all(provenance.module_path(m).is_file() for m in declared), kind
        assert not set(declared) & provenance.NOT_COMPUTATION, kind


def test_import_closure_follows_imports_transitively_but_not_through_presentation():
    closure = provenance.import_closure("rl.train")
    assert {"rl.feedback", "eeg.streaming", "sim.rewards", "sim.observer", "sim.scene", "sim.geometry"} <= closure  # eeg.streaming via rl.feedback
    assert not closure & {"progress", "errors", "store", "artefacts", "report.build", "eeg.decoder"}
    assert "sim.observer" not in provenance.import_closure("report.build")


@pytest.fixture
def source(tmp_path, monkeypatch):
    """A copy of the rlihf sources that the digests read instead of the installed ones."""
    copy = tmp_path / "rlihf_cli"
    shutil.copytree(provenance.SOURCE_ROOT, copy, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(provenance, "SOURCE_ROOT", copy)
    return copy


def _keys() -> dict[str, str]:
    return {kind: artefact_key(kind, 1, {"x": 1}, {"input": "abc"}) for kind in KINDS}


def _changed(before: dict[str, str]) -> set[str]:
    after = _keys()
    return {kind for kind in KINDS if after[kind] != before[kind]}


def _edit_code(path) -> None:
    path.write_text(path.read_text() + "\n_EDITED_FOR_A_TEST = 1\n")


@pytest.mark.parametrize("module", ["sim/rewards.py", "sim/observer.py", "sim/scene.py"])
def test_a_code_edit_in_the_simulation_rekeys_policies_and_evaluations_only(source, module):
    before = _keys()
    _edit_code(source / module)
    changed = _changed(before)
    assert {"policy", "evaluation"} <= changed and not changed & {"epochs", "decoder"}
    if module == "sim/observer.py":
        assert "report" not in changed  # the report draws the scene but never asks the observer


def test_a_code_edit_in_the_report_rekeys_only_reports(source):
    before = _keys()
    _edit_code(source / "report" / "build.py")
    assert _changed(before) == {"report"}
    _edit_code(source / "eeg" / "eegnet.py")
    assert _changed(before) == {"report", "decoder"}


def test_docstrings_comments_and_formatting_keep_keys(source):
    before = _keys()
    path = source / "sim" / "rewards.py"
    text = path.read_text()
    edited = text.replace('"""', '"""Reworded. ', 1)  # the module docstring
    edited = edited.replace("\ndef ", "\n# a new comment\n\n\ndef ", 1).replace("\nclass ", "\n\n\nclass ", 1)
    assert edited != text
    path.write_text(edited)
    assert _changed(before) == set()
    path.write_text(edited.replace("(", "( ", 1))  # whitespace inside a line
    assert _changed(before) == set()


def test_a_library_version_rekeys_the_kinds_it_computes(monkeypatch):
    before = _keys()
    real = provenance.library_version
    monkeypatch.setattr(provenance, "library_version", lambda name: "0.0.1-other" if name == "torch" else real(name))
    assert _changed(before) == {"decoder", "policy", "evaluation"}


def _policy_build(staging, work):
    (staging / "final.zip").write_bytes(b"not really a model")
    return {}


def test_manifest_records_what_made_it_and_ls_stale_names_the_difference(source, cli, monkeypatch, tmp_path):
    monkeypatch.setenv("COLUMNS", "300")
    root = tmp_path / "store"
    store = Store(root)
    full = {"seed": 0, "threads": 4}
    directory, _ = store.produce("policy", 1, {"seed": 0}, {}, _policy_build, full_config=full)
    manifest = json.loads((directory / MANIFEST).read_text())
    made_by = provenance.of_kind("policy")
    assert manifest["full_config"] == full and manifest["config"] == {"seed": 0}
    assert manifest["code"] == made_by.code and manifest["code_modules"] == made_by.modules
    assert set(manifest["code_modules"]) == set(provenance.MODULES["policy"]) and manifest["libraries"]["torch"] is not None
    store.produce("thing", 1, {}, {}, _policy_build)  # a kind no stage makes is never stale
    code, out, err = cli("ls", "--stale", "--store", root)
    assert code == 0 and out == "" and "no stale artefacts" in err

    _edit_code(source / "sim" / "rewards.py")
    assert provenance.differences(manifest) == ["code of sim.rewards changed"]
    code, out, _ = cli("ls", "--stale", "--store", root)
    assert code == 0 and directory.name[:12] in out and "code of sim.rewards changed" in out
    rebuilt, reused = store.produce("policy", 1, {"seed": 0}, {}, _policy_build)
    assert not reused and rebuilt != directory

    real = provenance.library_version
    monkeypatch.setattr(provenance, "library_version", lambda name: "9.9" if name == "robosuite" else real(name))
    code, out, _ = cli("ls", "--stale", "--store", root)
    assert f"robosuite {made_by.libraries['robosuite']} -> 9.9" in out and rebuilt.name[:12] in out
