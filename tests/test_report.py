"""`rlihf report` from a tiny smoke pipeline: files, figures, keys, numbers that agree with the evaluations."""

from __future__ import annotations

import csv
import json
import re
import shutil

import pytest

from conftest import FRONTAL_8, store_epochset, strong_errp_cohort
from rlihf_cli.artefacts import Evaluation, Policy, Report
from rlihf_cli.report.stats import phases_for, run_phase_values
from rlihf_cli.rl.evaluate import EvaluationConfig, evaluate_policy, evaluate_reference
from rlihf_cli.rl.sac_settings import SACSettings
from rlihf_cli.rl.train import run as train
from rlihf_cli.rl.train_config import TrainConfig
from rlihf_cli.sim.env import TaskConfig
from rlihf_cli.sim.scene import SceneConfig
from rlihf_cli.store import Store

FIGURE_FILES = ("fig4_return_per_subject.png", "fig5_decoder_accuracy.png", "fig6_feedback_weight.png", "fig7_trajectories.png",
                "fig8_feedback_weight_one_subject.png", "fig9_decoder_vs_success.png")
SHORT_TASK = TaskConfig(scene=SceneConfig(horizon=60))
TINY_SAC = SACSettings(learning_starts=50, batch_size=32, net_arch=(32, 32))


def _train_and_evaluate(store, reward, epochs=None, decoder=None, **overrides):
    config = TrainConfig(**{"reward": reward, "subject": "2" if reward == "rlihf" else None, "steps": 240, "eval_every": 80,
                            "sac": TINY_SAC, "task": SHORT_TASK, **overrides})
    return evaluate_policy(train(config, store, epochs, decoder), store, EvaluationConfig(rollouts=1))


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """sparse, dense and RLIHF runs of 240 steps (subject 2), each evaluated with one rollout per checkpoint;
    RLIHF at w_hf 0.1 with one decoder and at w_hf 0.4 with another, and the random reference in their task."""
    from rlihf_cli.eeg import decoder as decoder_stage

    store = Store(tmp_path_factory.mktemp("store"))
    epochs = store_epochset(store, strong_errp_cohort(n_epochs=60), 64.0, FRONTAL_8, "report")
    decoders = [decoder_stage.run(decoder_stage.DecoderConfig(max_epochs=1, patience=1, batch_size=32, seed=seed), epochs, store, threads=1)
                for seed in (0, 1)]
    evaluations = {reward: _train_and_evaluate(store, reward, epochs, decoders[0]) for reward in ("sparse", "dense", "rlihf")}
    evaluations["rlihf 0.4"] = _train_and_evaluate(store, "rlihf", epochs, decoders[1], w_hf=0.4)
    evaluations["random"] = evaluate_reference("random", store, EvaluationConfig(rollouts=1), task=SHORT_TASK)
    return store, evaluations, epochs, decoders


def _copy(store: Store, tmp_path) -> Store:
    """A private copy of the smoke store that a test may add to."""
    shutil.copytree(store.root, tmp_path / "store")
    return Store(tmp_path / "store")


def test_report_holds_the_table_every_figure_and_the_keys(smoke, cli, tmp_path):
    store, evaluations, _, _ = smoke
    out = tmp_path / "report"
    code, stdout, _ = cli("report", "--store", store.root, "--out", out, "--quiet")
    assert code == 0 and len(stdout.split()) == 1
    names = {p.name for p in out.iterdir()}
    assert {"report.md", "report.html", "phase_table.csv", "comparisons.csv", "decoder_accuracy.csv", "probability_of_improvement.csv",
            "decoder_vs_success.csv", "verdict.json", *FIGURE_FILES} <= names
    markdown = (out / "report.md").read_text()
    assert ("| phase | method | n | success rate | thesis | return | path efficiency | thesis | path deviation (m) | thesis |"
            in markdown)
    caption = next(line for line in markdown.splitlines() if line.startswith("*Fig. 5"))
    assert "held-out" in caption and "simulated observer's label" in caption and "not on new EEG" in caption
    assert "below the thesis protocol of 150000 steps" in markdown
    for evaluation in evaluations.values():
        assert evaluation.key[:12] in markdown
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == len(FIGURE_FILES)
    from matplotlib.image import imread

    for figure in FIGURE_FILES:
        data = (out / figure).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
        assert imread(out / figure)[..., :3].std() > 0.05  # not a blank canvas


def test_table_numbers_agree_with_the_evaluation_artefacts(smoke, tmp_path):
    from rlihf_cli.report.build import run as build_report

    store, evaluations, _, _ = smoke
    report = build_report(store, out=tmp_path / "r")
    phases = phases_for(240)
    with open(report.directory / report.TABLE, newline="") as fh:
        rows = {(r["phase"], r["method"]): r for r in csv.DictReader(fh)}
    for reward, method in (("dense", "RL dense"), ("sparse", "RL sparse"), ("rlihf", "RLIHF (w_hf = 0.1)")):
        expected = run_phase_values(evaluations[reward].rows(), "path_deviation", phases)
        for phase, value in expected.items():
            row = rows[(phase, method)]
            assert float(row["path_deviation_mean"]) == pytest.approx(value) and row["path_deviation_n"] == "1"
            assert float(row["path_deviation_iqm"]) == float(row["path_deviation_iqm_low"]) == pytest.approx(value)  # one run
    assert (rows[("Late", "RL dense")]["success_thesis_mean"], rows[("Late", "RL dense")]["success_thesis_std"]) == ("0.54", "0.45")
    assert rows[("Late", "RLIHF (w_hf = 0.4)")]["path_deviation_thesis_mean"] == "0.45" and rows[("Late", "RL sparse")]["return_unified_thesis_mean"] == ""
    with open(report.directory / report.TESTS, newline="") as fh:
        tests = list(csv.reader(fh))[1:]
    assert tests and all("too few runs" in row[-1] for row in tests)  # one run per condition: no test claimed
    with open(report.directory / "probability_of_improvement.csv", newline="") as fh:
        improvements = list(csv.DictReader(fh))
    assert len(improvements) == 3 * 4 * 2 * 2  # phases x metrics x RLIHF weights x baselines
    assert all(r["note"].startswith("too few runs") and r["n_rlihf"] == r["n_baseline"] == "1" for r in improvements)


def test_verdict_says_the_runs_are_too_few_and_below_the_budget(smoke, tmp_path):
    from rlihf_cli.report.build import run as build_report
    from rlihf_cli.report.verdict import STATUSES

    store, evaluations, _, decoders = smoke
    report = build_report(store, out=tmp_path / "r")
    verdict = json.loads((tmp_path / "r" / "verdict.json").read_text())
    assert {"paragraph", "findings", "rules", "steps", "below_thesis_budget"} <= verdict.keys() and verdict["below_thesis_budget"]
    assert all(f["status"] in STATUSES and f["text"] and f["thesis"] for f in verdict["findings"])
    above = [f for f in verdict["findings"] if f["name"] == "above_sparse"]
    assert [f["condition"] for f in above] == ["RLIHF (w_hf = 0.1)", "RLIHF (w_hf = 0.4)"] and {f["status"] for f in above} == {"too few runs"}
    markdown = (tmp_path / "r" / "report.md").read_text()
    assert markdown.index("## Verdict") < markdown.index("## Phase table") and verdict["paragraph"] in markdown
    assert "below the thesis's 150000 steps" in verdict["paragraph"] and "Too few runs (fewer than 3 a side" in verdict["paragraph"]
    assert "0.54 ± 0.45" in markdown and "0.45 ± 0.10 †" in markdown  # the thesis's numbers beside ours; † at w_hf 0.4
    assert [v["status"] for v in report.summary["verdict"]] == [f["status"] for f in verdict["findings"]]
    with open(tmp_path / "r" / "decoder_vs_success.csv", newline="") as fh:
        points = list(csv.DictReader(fh))
    for decoder, name in zip(decoders, ("rlihf", "rlihf 0.4")):
        balanced = next(m["balanced_accuracy"] for m in decoder.metrics() if m["model"] == "eegnet" and m["subject"] == "02")
        mine = [p for p in points if p["policy"] == evaluations[name].summary["policy"]]
        assert len(mine) == 1 and float(mine[0]["held_out_balanced_accuracy"]) == pytest.approx(balanced)
        late = run_phase_values(evaluations[name].rows(), "success", phases_for(240))["Late"]
        assert float(mine[0]["late_success"]) == pytest.approx(late)


def test_report_on_partial_results_lists_what_is_missing(tmp_path, cli):
    store = Store(tmp_path / "store")
    evaluate_reference("random", store, EvaluationConfig(rollouts=1), task=SHORT_TASK)
    code, _, err = cli("report", "--store", store.root, "--out", tmp_path / "out")
    assert code == 0 and "missing RL sparse, RL dense, RLIHF (w_hf = 0.1)" in err
    assert "missing" in (tmp_path / "out" / "report.md").read_text()
    code, out, err = cli("report", "--store", tmp_path / "empty", "--quiet")
    assert code == 2 and "no evaluations" in err and out == ""


def _old_task() -> dict:
    """The default task as runs recorded it before impratio and the newer shaping fields existed."""
    task = json.loads(json.dumps(TaskConfig().to_dict()))
    del task["scene"]["impratio"]
    task["rewards"] = {k: v for k, v in task["rewards"].items() if k not in ("centring_scale", "lift_share", "grasp_distance")}
    return task


def _merged(base: dict, changes: dict) -> dict:
    return {**base, **{k: _merged(base[k], v) if isinstance(v, dict) and isinstance(base.get(k), dict) else v for k, v in changes.items()}}


EVALUATION_CONFIG = {"rollouts": 5, "seed_base": 1_000_000}


def _fake_run(policy_key, evaluation_key, reward="dense", seed=0, inputs=None, evaluation=EVALUATION_CONFIG, **config):
    """A run as the report sees it, without training: ``config`` changes the recorded policy config."""
    from types import SimpleNamespace

    from rlihf_cli.report.results import Run

    full = {"reward": reward, "seed": seed, "subject": None, "steps": 150000} | config
    full["task"] = _merged(_old_task(), config.get("task", {}))
    policy = SimpleNamespace(key=policy_key, config=full, manifest={"inputs": inputs or {}})
    summary = {"policy": policy_key, "reward": reward, "seed": seed, "w_hf": config.get("w_hf")}
    return Run(SimpleNamespace(key=evaluation_key, config=evaluation, summary=summary), policy, [])


def _fake_reference(name, evaluation_key, **task):
    from types import SimpleNamespace

    from rlihf_cli.report.results import Run

    config = EVALUATION_CONFIG | {"reference": name, "task": _merged(TaskConfig().to_dict(), task)}
    return Run(SimpleNamespace(key=evaluation_key, config=config, summary={"policy": name, "reward": name}), None, [])


def test_report_refuses_to_pool_different_training_settings_or_a_policy_evaluated_twice():
    from rlihf_cli.errors import BadInput
    from rlihf_cli.report.results import check_comparable

    seeds = [_fake_run("a" * 64, "e1" * 32, seed=0), _fake_run("b" * 64, "e2" * 32, seed=1)]
    check_comparable(seeds)  # replicates differ only in seed
    variant = _fake_run("c" * 64, "e3" * 32, seed=2, task={"rewards": {"reach_scales": [2.0]}})
    with pytest.raises(BadInput, match=r"RL dense pools policies .*aaaaaaaa and cccccccc differ in task\.rewards\.reach_scales"):
        check_comparable(seeds + [variant])
    check_comparable(seeds + [_fake_run("c" * 64, "e3" * 32, reward="sparse", task={"rewards": {"reach_scales": [2.0]}})])  # another condition
    with pytest.raises(BadInput, match=r"policy aaaaaaaa has 2 evaluations \(e1e1e1e1, e4e4e4e4\)"):
        check_comparable(seeds + [_fake_run("a" * 64, "e4" * 32)])


def test_settings_recorded_before_a_field_existed_compare_as_what_those_runs_used():
    from rlihf_cli.errors import BadInput
    from rlihf_cli.report.results import check_comparable

    old = _fake_run("a" * 64, "e1" * 32, seed=0)  # no sac.demos, no centring_scale, lift_share, grasp_distance
    check_comparable([old, _fake_run("b" * 64, "e2" * 32, seed=1, sac={"demos": 0})])
    with pytest.raises(BadInput, match=r"differ in sac\.demos"):
        check_comparable([old, _fake_run("b" * 64, "e2" * 32, seed=1, sac={"demos": 20})])
    check_comparable([old, _fake_run("b" * 64, "e2" * 32, seed=1, sac={"demos": 0, "expert_starts": 0.0})])
    with pytest.raises(BadInput, match=r"differ in sac\.expert_starts"):
        check_comparable([old, _fake_run("b" * 64, "e2" * 32, seed=1, sac={"expert_starts": 0.5})])
    # a scene recorded before impratio existed ran at robosuite's 20, not at today's 10
    check_comparable([old, _fake_run("b" * 64, "e2" * 32, seed=1, task={"rewards": {"reach_scales": [2.0, 10.0]}, "scene": {"impratio": 20.0}})])
    with pytest.raises(BadInput, match=r"differ in task\.scene\.impratio"):
        check_comparable([old, _fake_run("b" * 64, "e2" * 32, seed=1, task={"rewards": {"reach_scales": [2.0, 10.0]}, "scene": {"impratio": 10.0}})])
    new_shaping = {"rewards": {"reach_scales": [2.0, 10.0], "centring_scale": 50.0, "lift_share": 0.4, "grasp_distance": 0.03}}
    with pytest.raises(BadInput, match=r"differ in task\.rewards\.centring_scale, task\.rewards\.grasp_distance, task\.rewards\.lift_share"):
        check_comparable([old, _fake_run("b" * 64, "e2" * 32, seed=1, task=new_shaping)])
    # the shaping does not shape sparse runs: older and newer sparse runs are one condition
    check_comparable([_fake_run("c" * 64, "e3" * 32, reward="sparse", seed=0),
                      _fake_run("d" * 64, "e4" * 32, reward="sparse", seed=1, task=new_shaping)])


# -- what may be pooled -----------------------------------------------------------------------------


def test_report_refuses_to_pool_rlihf_runs_made_from_different_inputs():
    from rlihf_cli.errors import BadInput
    from rlihf_cli.report.results import check_comparable

    feedback = {"epochs": "a1" * 32, "decoder": "d1" * 32}

    def rlihf(key, subject, inputs=feedback, w_hf=0.1, **config):
        return _fake_run(key * 64, key * 64, reward="rlihf", subject=subject, w_hf=w_hf, inputs=inputs, **config)

    pooled = [rlihf("a", "01"), rlihf("b", "02")]
    check_comparable(pooled)  # replicates: one decoder, one epoch set, subjects differ
    with pytest.raises(BadInput, match=r"RLIHF \(w_hf = 0\.1\) pools policies .*aaaaaaaa and cccccccc differ in input decoder \(d1d1d1d1 vs d2d2d2d2\)"):
        check_comparable(pooled + [rlihf("c", "03", feedback | {"decoder": "d2" * 32})])
    with pytest.raises(BadInput, match=r"differ in input epochs \(a1a1a1a1 vs a2a2a2a2\)"):
        check_comparable(pooled + [rlihf("c", "03", feedback | {"epochs": "a2" * 32})])
    with pytest.raises(BadInput, match=r"differ in evaluation\.rollouts"):
        check_comparable(pooled + [rlihf("c", "03", evaluation=EVALUATION_CONFIG | {"rollouts": 2})])
    check_comparable(pooled + [rlihf("c", "03", feedback | {"decoder": "d2" * 32}, w_hf=0.4)])  # another condition: Fig. 6 may mix


def test_report_refuses_policies_trained_in_different_tasks():
    from rlihf_cli.errors import BadInput
    from rlihf_cli.report.results import check_comparable

    short = {"scene": {"horizon": 60}}
    check_comparable([_fake_run("a" * 64, "e1" * 32, reward="sparse", task=short), _fake_run("b" * 64, "e2" * 32, task=short)])
    with pytest.raises(BadInput, match=r"trained in different tasks \(aaaaaaaa and bbbbbbbb differ in scene\.horizon\)"):
        check_comparable([_fake_run("a" * 64, "e1" * 32, reward="sparse", task=short), _fake_run("b" * 64, "e2" * 32)])


def test_references_are_matched_to_the_policies_task():
    from rlihf_cli.errors import BadInput
    from rlihf_cli.report.results import match_references

    policy = _fake_run("a" * 64, "e1" * 32, task={"scene": {"horizon": 60, "impratio": 10.0}})
    beside, default = _fake_reference("expert", "e2" * 32, scene={"horizon": 60}), _fake_reference("expert", "e3" * 32)
    kept, left_out = match_references([policy, beside, default])
    assert kept == [policy, beside] and left_out == [default]
    with pytest.raises(BadInput, match=r"expert reference was evaluated only in other tasks .*e3e3e3e3.*`rlihf evaluate --policy expert --task-of aaaaaaaaaaaa`"):
        match_references([policy, default])
    assert match_references([default]) == ([default], [])  # no policy: nothing to match


def test_fig5_reads_every_decoder_the_policies_used(smoke, tmp_path):
    from rlihf_cli.report.build import run as build_report

    store, evaluations, epochs, decoders = smoke
    report = build_report(store, out=tmp_path / "r")
    with open(report.directory / "decoder_accuracy.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert {(r["decoder"], r["epochs"]) for r in rows} == {(d.key, epochs.key) for d in decoders}
    for decoder, name in zip(decoders, ("rlihf", "rlihf 0.4")):
        held_out = {m["subject"]: m["accuracy"] for m in decoder.metrics() if m["model"] == "eegnet"}
        mine = {r["subject"]: r for r in rows if r["decoder"] == decoder.key}
        assert mine.keys() == held_out.keys() == {"01", "02", "03"}
        assert all(float(mine[s]["held_out_accuracy"]) == pytest.approx(held_out[s]) for s in held_out)
        policy = Policy.resolve(store, evaluations[name].summary["policy"])
        assert float(mine["02"]["online_accuracy"]) == pytest.approx(policy.feedback["online_accuracy"])
        assert [mine[s]["online_runs"] for s in ("01", "02", "03")] == ["0", "1", "0"]
    assert report.summary["feedback_sources"] == [{"decoder": d.key, "epochs": epochs.key} for d in sorted(decoders, key=lambda d: d.key)]
    assert [d.key[:12] in (report.directory / "report.md").read_text() for d in decoders] == [True, True]


def test_report_command_refuses_a_condition_whose_runs_used_different_decoders(smoke, cli, tmp_path):
    store, evaluations, epochs, decoders = smoke
    store = _copy(store, tmp_path)
    other = _train_and_evaluate(store, "rlihf", epochs, decoders[0], w_hf=0.4, subject="3")
    reports = len(store.manifests("report"))
    code, out, err = cli("report", "--store", store.root, "--out", tmp_path / "out", "--quiet")
    assert code == 2 and out == "" and len(store.manifests("report")) == reports
    assert "RLIHF (w_hf = 0.4) pools policies" in err and other.summary["policy"][:8] in err
    assert evaluations["rlihf 0.4"].summary["policy"][:8] in err
    assert f"input decoder ({decoders[1].key[:8]} vs {decoders[0].key[:8]})" in err


def test_references_are_evaluated_in_the_policies_task_or_the_report_says_how(smoke, cli, tmp_path):
    store, evaluations, _, _ = smoke
    store = _copy(store, tmp_path)
    default_expert = evaluate_reference("expert", store, EvaluationConfig(rollouts=1))  # the default task, horizon 1000
    code, _, err = cli("report", "--store", store.root, "--out", tmp_path / "out", "--quiet")
    assert code == 2 and default_expert.key[:8] in err
    command = re.search(r"`rlihf (evaluate --policy expert --task-of \w+)`", err).group(1).split()
    code, out, err = cli(*command, "--store", store.root, "--rollouts", "1", "--quiet")
    assert code == 0, err
    beside = Evaluation.resolve(store, out.strip())
    assert beside.config["task"]["scene"]["horizon"] == 60 and all(r["steps"] <= 60 for r in beside.rows())
    code, key, err = cli("report", "--store", store.root, "--out", tmp_path / "out", "--quiet")
    assert code == 0, err
    report = Report.resolve(store, key.strip())
    assert report.summary["left_out"] == [default_expert.key] and beside.key in report.summary["evaluations"]
    assert f"expert evaluation {default_expert.key[:12]}" in (tmp_path / "out" / "report.md").read_text()
