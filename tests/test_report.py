"""`rlihf report` from a tiny smoke pipeline: files, figures, keys, numbers that agree with the evaluations."""

from __future__ import annotations

import csv

import pytest

from conftest import FRONTAL_8, store_epochset, strong_errp_cohort
from rlihf_cli.report.stats import phases_for, run_phase_values
from rlihf_cli.rl.evaluate import EvaluationConfig, evaluate_policy, evaluate_reference
from rlihf_cli.rl.train import SACSettings, TrainConfig, run as train
from rlihf_cli.sim.env import TaskConfig
from rlihf_cli.sim.scene import SceneConfig
from rlihf_cli.store import Store

SHORT_TASK = TaskConfig(scene=SceneConfig(horizon=60))
TINY_SAC = SACSettings(learning_starts=50, batch_size=32, net_arch=(32, 32))


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """sparse, dense and RLIHF runs of 240 steps (subject 2), each evaluated with one rollout per checkpoint."""
    from rlihf_cli.eeg import decoder as decoder_stage

    store = Store(tmp_path_factory.mktemp("store"))
    epochs = store_epochset(store, strong_errp_cohort(n_epochs=60), 64.0, FRONTAL_8, "report")
    decoder = decoder_stage.run(decoder_stage.DecoderConfig(max_epochs=1, patience=1, batch_size=32), epochs, store, threads=1)
    evaluations = {}
    for reward in ("sparse", "dense", "rlihf"):
        config = TrainConfig(reward=reward, subject="2" if reward == "rlihf" else None, steps=240, eval_every=80, sac=TINY_SAC, task=SHORT_TASK)
        policy = train(config, store, epochs, decoder)
        evaluations[reward] = evaluate_policy(policy, store, EvaluationConfig(rollouts=1))
    evaluations["random"] = evaluate_reference("random", store, EvaluationConfig(rollouts=1), task=SHORT_TASK)
    return store, evaluations


def test_report_holds_the_table_every_figure_and_the_keys(smoke, cli, tmp_path):
    store, evaluations = smoke
    out = tmp_path / "report"
    code, stdout, _ = cli("report", "--store", store.root, "--out", out, "--quiet")
    assert code == 0 and len(stdout.split()) == 1
    names = {p.name for p in out.iterdir()}
    assert {"report.md", "report.html", "phase_table.csv", "comparisons.csv", "fig4_return_per_subject.png",
            "fig5_decoder_accuracy.png", "fig6_feedback_weight.png", "fig7_trajectories.png"} <= names
    markdown = (out / "report.md").read_text()
    assert "| phase | method | success rate | path efficiency | path deviation (m) |" in markdown
    assert "below the thesis protocol of 150000 steps" in markdown
    for evaluation in evaluations.values():
        assert evaluation.key[:12] in markdown
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 4
    from matplotlib.image import imread

    for figure in ("fig4_return_per_subject.png", "fig5_decoder_accuracy.png", "fig6_feedback_weight.png", "fig7_trajectories.png"):
        data = (out / figure).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
        assert imread(out / figure)[..., :3].std() > 0.05  # not a blank canvas


def test_table_numbers_agree_with_the_evaluation_artefacts(smoke, tmp_path):
    from rlihf_cli.report.build import run as build_report

    store, evaluations = smoke
    report = build_report(store, out=tmp_path / "r")
    phases = phases_for(240)
    with open(report.directory / report.TABLE, newline="") as fh:
        rows = {(r["phase"], r["method"]): r for r in csv.DictReader(fh)}
    for reward, method in (("dense", "RL dense"), ("sparse", "RL sparse"), ("rlihf", "RLIHF (w_hf = 0.1)")):
        expected = run_phase_values(evaluations[reward].rows(), "path_deviation", phases)
        for phase, value in expected.items():
            row = rows[(phase, method)]
            assert float(row["path_deviation_mean"]) == pytest.approx(value) and row["path_deviation_n"] == "1"
    with open(report.directory / report.TESTS, newline="") as fh:
        tests = list(csv.reader(fh))[1:]
    assert tests and all("too few runs" in row[-1] for row in tests)  # one run per condition: no test claimed


def test_report_on_partial_results_lists_what_is_missing(tmp_path, cli):
    store = Store(tmp_path / "store")
    evaluate_reference("random", store, EvaluationConfig(rollouts=1), task=SHORT_TASK)
    code, _, err = cli("report", "--store", store.root, "--out", tmp_path / "out")
    assert code == 0 and "missing RL sparse, RL dense, RLIHF (w_hf = 0.1)" in err
    assert "missing" in (tmp_path / "out" / "report.md").read_text()
    code, out, err = cli("report", "--store", tmp_path / "empty", "--quiet")
    assert code == 2 and "no evaluations" in err and out == ""


def _fake_run(policy_key, evaluation_key, reward="dense", seed=0, **config):
    from types import SimpleNamespace

    from rlihf_cli.report.results import Run

    full = {"reward": reward, "seed": seed, "subject": None, "steps": 150000, "task": {"rewards": {"reach_scales": [2.0, 10.0]}}} | config
    policy = SimpleNamespace(key=policy_key, config=full)
    evaluation = SimpleNamespace(key=evaluation_key, summary={"policy": policy_key, "reward": reward, "seed": seed})
    return Run(evaluation, policy, [])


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
