"""`rlihf evaluate`: checkpoint rollouts, stored trajectories, reference policies, cache hits, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from rlihf_cli.artefacts import Evaluation
from rlihf_cli.rl.evaluate import EvaluationConfig, evaluate_policy, evaluate_reference
from rlihf_cli.rl.sac_settings import SACSettings
from rlihf_cli.rl.train import run
from rlihf_cli.rl.train_config import TrainConfig
from rlihf_cli.progress import Silent
from rlihf_cli.sim import metrics
from rlihf_cli.sim.env import TaskConfig
from rlihf_cli.sim.scene import SceneConfig
from rlihf_cli.store import Store

SHORT_TASK = TaskConfig(scene=SceneConfig(horizon=60))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    store = Store(tmp_path_factory.mktemp("store"))
    config = TrainConfig(reward="dense", steps=200, eval_every=100, task=SHORT_TASK,
                         sac=SACSettings(learning_starts=50, batch_size=32, net_arch=(32, 32)))
    return store, run(config, store)


def test_every_checkpoint_is_rolled_out_and_its_metrics_match_the_trajectories(trained):
    store, policy = trained
    evaluation = evaluate_policy(policy, store, EvaluationConfig(rollouts=2))
    rows = evaluation.rows()
    assert [(r["step"], r["rollout"], r["seed"]) for r in rows] == [(100, 0, 1_000_000), (100, 1, 1_000_001), (200, 0, 1_000_000), (200, 1, 1_000_001)]
    assert all(r["steps"] == 60 and not r["success"] for r in rows)
    for r in rows:
        eef, ideal = evaluation.trajectory(r["step"], r["rollout"])
        assert eef.shape == (61, 3)
        assert r["path_deviation"] == pytest.approx(metrics.path_deviation(eef, ideal), rel=1e-5)
        assert r["path_efficiency"] == pytest.approx(metrics.path_efficiency(eef, ideal), rel=1e-5)
    curve = evaluation.summary["curve"]
    assert [c["step"] for c in curve] == [100, 200]
    assert curve[0]["return_mean"] == pytest.approx(np.mean([r["return_unified"] for r in rows[:2]]), abs=1e-3)
    assert evaluation.manifest["inputs"] == {"policy": policy.key}
    again = evaluate_policy(policy, store, EvaluationConfig(rollouts=2))
    assert again.reused and again.key == evaluation.key
    assert evaluate_policy(policy, store, EvaluationConfig(rollouts=1)).key != evaluation.key


def test_the_expert_reference_succeeds_and_random_does_not(tmp_path):
    store = Store(tmp_path / "store")
    expert = evaluate_reference("expert", store, EvaluationConfig(rollouts=2))
    assert [r["step"] for r in expert.rows()] == [0, 0] and all(r["success"] for r in expert.rows())
    assert expert.summary["curve"][0]["return_mean"] > 15
    random = evaluate_reference("random", store, EvaluationConfig(rollouts=1), task=SHORT_TASK)
    assert not random.rows()[0]["success"]
    assert {m["key"] for m in store.manifests(Evaluation.kind)} == {expert.key, random.key}


def test_evaluate_command_prints_one_key_per_policy_and_refuses_bad_input(trained, cli, tmp_path):
    store, policy = trained
    code, out, _ = cli("evaluate", "--store", store.root, "--rollouts", "2", "--quiet")
    assert code == 0 and out.split() == [evaluate_policy(policy, store, EvaluationConfig(rollouts=2)).key]
    empty = tmp_path / "empty"
    for args, fragment in [
        (("--store", store.root, "--rollouts", "0"), "--rollouts"),
        (("--store", store.root, "--policy", "ffffffff"), "ffffffff"),
        (("--store", empty), "no policy artefacts"),
        (("--store", store.root, "--policy", "oracle"), "oracle"),
        (("--store", store.root, "--jobs", "0"), "--jobs"),
        (("--store", store.root, "--policy", "random", "--task-of", "ffffffff"), "ffffffff"),
        (("--store", store.root, "--task-of", policy.key[:8]), "--task-of"),
    ]:
        code, out, err = cli("evaluate", *args, "--quiet")
        assert code == 2 and fragment in err and out == "", (args, err)
    assert not empty.exists() or Store(empty).manifests() == []


def test_worker_processes_give_the_same_rollouts_as_one_process(trained, tmp_path):
    from rlihf_cli.rl.evaluate import _evaluate
    from rlihf_cli.sim.observer import ObserverConfig

    store, policy = trained
    targets = [(step, str(path)) for step, path in policy.checkpoints()] + [(0, "random")]
    outputs = {}
    for jobs in (1, 2):
        staging = tmp_path / f"jobs{jobs}"
        staging.mkdir()
        summary = _evaluate(targets, SHORT_TASK, EvaluationConfig(rollouts=2), ObserverConfig(), Silent(), "test", staging, jobs)
        with np.load(staging / Evaluation.TRAJECTORIES) as npz:
            outputs[jobs] = ((staging / Evaluation.ROLLOUTS).read_text(), {k: npz[k] for k in npz.files}, summary)
    (rows1, arrays1, summary1), (rows2, arrays2, summary2) = outputs[1], outputs[2]
    assert rows1 == rows2 and summary1 == summary2
    assert arrays1.keys() == arrays2.keys() and len(arrays1) == 2 * 2 * len(targets)
    assert all(np.array_equal(arrays1[k], arrays2[k]) for k in arrays1)
    assert not np.array_equal(arrays1["step_100_rollout_0_eef"], arrays1["step_100_rollout_1_eef"])  # the seeds differ


def test_references_are_evaluated_in_the_task_the_policies_were_trained_in(trained, cli):
    store, policy = trained  # a dense policy trained at horizon 60
    code, out, err = cli("evaluate", "--store", store.root, "--policy", "random", "--rollouts", "1", "--quiet")
    assert code == 0, err
    beside = Evaluation.resolve(store, out.strip())
    assert beside.config["task"]["scene"]["horizon"] == 60 and [r["steps"] for r in beside.rows()] == [60]
    assert evaluate_reference("random", store, EvaluationConfig(rollouts=1), task=SHORT_TASK).key == beside.key
    code, out, _ = cli("evaluate", "--store", store.root, "--policy", "random", "--task-of", policy.key[:8], "--rollouts", "1", "--quiet")
    assert code == 0 and out.split() == [beside.key]  # named explicitly: the same task, the same evaluation
    # the dense shaping does not change the evaluation task, so the reference's key does not depend on it
    from dataclasses import replace

    reshaped = replace(SHORT_TASK, rewards=replace(SHORT_TASK.rewards, reach_scales=(2.0,)))
    assert evaluate_reference("random", store, EvaluationConfig(rollouts=1), task=reshaped).key == beside.key


def test_references_beside_policies_of_several_tasks_need_task_of():
    from types import SimpleNamespace

    from rlihf_cli.errors import BadInput
    from rlihf_cli.rl.evaluate import evaluation_task, reference_task

    def policy(key, task):
        return SimpleNamespace(key=key * 64, config={"task": task.to_dict()})

    long, short = TaskConfig(), SHORT_TASK
    assert reference_task([policy("a", short), policy("b", short)]) == evaluation_task(short.to_dict())
    assert reference_task([]) == TaskConfig()
    with pytest.raises(BadInput, match=r"2 different tasks \(aaaaaaaa, cccccccc; bbbbbbbb\); pass --task-of KEY"):
        reference_task([policy("a", short), policy("b", long), policy("c", short)])
