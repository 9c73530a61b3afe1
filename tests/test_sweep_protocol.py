"""`rlihf sweep` without Ray: protocol files, presets, the plan's nodes, keys and estimate, bad input."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from conftest import FRONTAL_8, store_epochset, strong_errp_cohort
from rlihf_cli.artefacts import Decoder, Evaluation, Policy
from rlihf_cli.errors import BadInput
from rlihf_cli.rl.evaluate import EvaluationConfig
from rlihf_cli.rl.sac_settings import SACSettings
from rlihf_cli.rl.train import TrainConfig
from rlihf_cli.sim.env import TaskConfig
from rlihf_cli.store import Store
from rlihf_cli.sweep import plan as plans
from rlihf_cli.sweep.protocol import Condition, load_preset, parse

MINIMAL = """
name = "mini"
seeds = [0]
[subjects]
select = "listed"
ids = ["1"]
[budget]
steps = 200
eval_every = 100
[[conditions]]
reward = "sparse"
[[conditions]]
reward = "rlihf"
w_hf = [0.1]
"""


def refused(text: str, *named: str) -> str:
    with pytest.raises(BadInput) as caught:
        parse(text, "lab.toml")
    message = str(caught.value)
    assert message.startswith("protocol lab.toml") and message.rstrip().endswith(".") and "\n" not in message, message
    for name in named:
        assert name in message, f"{name!r} not named in: {message}"
    return message


# -- presets ----------------------------------------------------------------------------------------


def test_thesis_preset_is_make_reproduces_protocol():
    thesis = load_preset("thesis")
    assert thesis.seeds == (0, 1, 2, 3, 4) and thesis.subjects.select == "all"
    assert [c.name for c in thesis.conditions] == ["sparse", "dense", "rlihf w_hf=0.1", "rlihf w_hf=0.4", "rlihf w_hf=0.7"]
    # what `rlihf train --reward rlihf --subject 07 --seed 3 --w-hf 0.4 --expert-starts 0.5 --demos 20` builds from its defaults
    cli = TrainConfig(reward="rlihf", subject="07", seed=3, w_hf=0.4, sac=SACSettings(demos=20, expert_starts=0.5))
    assert thesis.train_config(thesis.conditions[3], "07", 3) == cli
    assert thesis.train_config(thesis.conditions[0], None, 0).as_key_config() == TrainConfig(
        reward="sparse", sac=SACSettings(demos=20, expert_starts=0.5)).as_key_config()
    # `rlihf evaluate` (and --policy expert / random) with its defaults
    assert thesis.evaluation == EvaluationConfig() and thesis.references == ("expert", "random")
    assert thesis.reference_task == TaskConfig()
    assert thesis.decoder == plans.DecoderConfig()


def test_lite_and_smoke_presets():
    lite = load_preset("lite")
    assert lite.subjects.ranks == ("best", "median", "worst") and lite.seeds == (0, 1, 2)
    assert [c.name for c in lite.conditions] == ["sparse", "dense", "rlihf w_hf=0.1", "rlihf w_hf=0.7"]
    assert (lite.steps, lite.eval_every, lite.evaluation.rollouts) == (150_000, 10_000, 5)
    smoke = load_preset("smoke")
    assert smoke.steps <= 400 and smoke.decoder.max_epochs == 1 and smoke.scene.horizon == 100


def test_unknown_preset():
    with pytest.raises(BadInput, match="--preset must be one of thesis, lite, smoke, not 'huge'"):
        load_preset("huge")


# -- reading a protocol -----------------------------------------------------------------------------


def test_minimal_protocol_takes_the_stage_defaults():
    p = parse(MINIMAL, "lab.toml")
    assert p.conditions == (Condition("sparse"), Condition("rlihf", 0.1))
    assert p.sac == SACSettings() and p.feedback == "streaming" and p.scene.horizon == 1000
    assert p.train_config(p.conditions[1], "01", 0) == TrainConfig(reward="rlihf", subject="01", steps=200, eval_every=100)


def test_linear_schedule_and_shaping():
    text = MINIMAL.replace('w_hf = [0.1]', 'w_hf = [0.1, 0.2]\nschedule = "linear"\nw_hf_end = 0.7') + (
        '[[conditions]]\nreward = "dense"\nshaping = ["reach_weight=0.2"]\n')
    p = parse(text, "lab.toml")
    assert [c.name for c in p.conditions] == ["sparse", "rlihf w_hf=0.1->0.7", "rlihf w_hf=0.2->0.7", "dense (reach_weight=0.2)"]
    config = p.train_config(p.conditions[3], None, 0)
    assert config.task.rewards.reach_weight == 0.2


@pytest.mark.parametrize("text, named", [
    ("name = 'x'\nseeds = [0", "not valid TOML"),
    (MINIMAL.replace("steps = 200\n", ""), "'budget.steps' is missing"),
    (MINIMAL.replace("seeds = [0]", 'seeds = "0"'), "'seeds' must be a list of integers"),
    (MINIMAL.replace("seeds = [0]", "seeds = []"), "'seeds' is an empty list"),
    (MINIMAL.replace("w_hf = [0.1]", "w_hf = [0.1, 12.0]"), "'conditions[1].w_hf' weights must lie in [0, 10], not 12"),
    (MINIMAL.replace("w_hf = [0.1]", "w_hf = 0.1"), "'conditions[1].w_hf' must be a list of numbers"),
    (MINIMAL.replace("eval_every = 100", "eval_every = 100\nepisodes = 3"), "unknown field 'budget.episodes'"),
    (MINIMAL.replace('reward = "sparse"', 'reward = "sparse"\nw_hf = [0.1]'), "'conditions[0].w_hf' only applies to reward 'rlihf'"),
    (MINIMAL.replace('w_hf = [0.1]', 'w_hf = [0.1]\nschedule = "linear"'), "'conditions[1].w_hf_end' is missing"),
    (MINIMAL.replace('[subjects]\nselect = "listed"\nids = ["1"]\n', ""), "'subjects' is missing"),
    (MINIMAL.replace('ids = ["1"]', 'ranks = ["top"]').replace('"listed"', '"decoder-accuracy"'), "'subjects.ranks' must be one of best, median, worst"),
    (MINIMAL + "[train]\nhorizon = 1.5\n", "'train.horizon' must be an integer, not 1.5"),
    (MINIMAL + "[train]\nfeedback = 'live'\n", "'train.feedback' must be one of streaming, lookup"),
    (MINIMAL + "[decoder]\nmax_epochs = 0\n", "[decoder]: --max-epochs 0 must be at least 1"),
    (MINIMAL + "[evaluation]\nreferences = ['oracle']\n", "'evaluation.references' must be one of expert, random"),
    (MINIMAL + '[[conditions]]\nreward = "sparse"\n', "condition sparse is listed twice"),
])
def test_bad_protocols_are_refused_naming_the_field(text, named):
    refused(text, named)


# -- the plan ---------------------------------------------------------------------------------------


@pytest.fixture
def cohort12(tmp_path):
    store = Store(tmp_path / "store")
    return store, store_epochset(store, strong_errp_cohort(n_subjects=12, n_epochs=12), 64.0, FRONTAL_8, "sweep-12")


def test_thesis_plan_has_190_runs_and_the_estimate_adds_up(cohort12):
    store, epochs = cohort12
    thesis = load_preset("thesis")
    plan = plans.make_plan(thesis, store, epochs)
    kinds = [n.kind for n in plan.nodes]
    assert kinds.count(Policy.kind) == 5 * (2 + 12 * 3) == 190
    assert kinds.count(Evaluation.kind) == 192 and kinds.count(Decoder.kind) == 1 and kinds.count("report") == 1
    assert all(n.key and not n.cached for n in plan.nodes) and plan.unresolved is None
    assert len({n.key for n in plan.nodes}) == len(plan.nodes)
    rlihf = [n for n in plan.nodes if n.kind == Policy.kind and n.condition.startswith("rlihf")]
    assert all(n.needs == ("decoder",) for n in rlihf) and {n.subject for n in rlihf} == set(epochs.subjects)
    # the estimate, from the default single-core speeds, computed here by hand
    demos = 20 * 1000 / plans.DEFAULT_EXPERT_STEPS_PER_S
    train = 10 * (150_000 / 33.0 + demos) + 180 * (150_000 / 30.0 + demos)
    evaluation = 190 * 15 * 5 * 1000 / plans.DEFAULT_EVALUATION_STEPS_PER_S + 2 * 5 * 1000 / plans.DEFAULT_EVALUATION_STEPS_PER_S
    decoder = 12 * 30 * (12 * 12) * 11 / 12 / plans.DEFAULT_DECODER_EPOCHS_PER_S
    assert plan.pending_cpu_hours == pytest.approx((train + evaluation + decoder + plans.REPORT_CPU_S) / 3600)
    assert 200 < plan.pending_cpu_hours < 350  # the "about 240 CPU-hours" for the training alone


def test_subjects_by_decoder_accuracy_wait_for_the_decoder(cohort12):
    store, epochs = cohort12
    plan = plans.make_plan(load_preset("lite"), store, epochs)
    placeholders = [n for n in plan.nodes if n.key is None]
    assert "chosen once decoder" in plan.unresolved
    assert {n.subject for n in placeholders if n.kind == Policy.kind} == {"<best>", "<median>", "<worst>"}
    assert len([n for n in placeholders if n.kind == Policy.kind]) == 3 * 3 * 2  # 3 seeds x 2 weights x 3 ranks
    assert plan.report.key is None and plan.report.work is None
    baselines = [n for n in plan.nodes if n.kind == Policy.kind and n.condition in ("sparse", "dense")]
    assert all(n.key and n.work for n in baselines)  # these need no decoder and can start at once


def write_metrics(directory: Path, accuracies: dict[str, float]) -> Decoder:
    directory.mkdir(parents=True)
    rows = ["subject,model,balanced_accuracy"] + [f"{s},eegnet,{a}" for s, a in accuracies.items()] + [f"{s},lda,0.99" for s in accuracies]
    (directory / Decoder.METRICS).write_text("\n".join(rows) + "\n")
    return Decoder(directory, {"key": "x" * 64})


def test_rank_subjects_best_median_worst(tmp_path):
    decoder = write_metrics(tmp_path / "a", {"01": 0.7, "02": 0.9, "03": 0.55, "04": 0.8, "05": 0.6})
    assert plans.rank_subjects(decoder, ("best", "median", "worst")) == [("best", "02"), ("median", "01"), ("worst", "03")]
    even = write_metrics(tmp_path / "b", {"01": 0.6, "02": 0.7, "03": 0.8, "04": 0.9})  # the lower middle one
    assert plans.rank_subjects(even, ("median",)) == [("median", "02")]
    two = write_metrics(tmp_path / "c", {"01": 0.6, "02": 0.7})  # worst is the median: one run, not two
    assert plans.rank_subjects(two, ("best", "median", "worst")) == [("best", "02"), ("median", "01")]


def test_listed_subject_not_in_the_epoch_set(cohort12):
    store, epochs = cohort12
    protocol = parse(MINIMAL.replace('ids = ["1"]', 'ids = ["1", "13"]'), "lab.toml")
    with pytest.raises(BadInput, match=r"protocol lab.toml: field 'subjects.ids' \(epoch set \w+\): there is no subject '13'"):
        plans.make_plan(protocol, store, epochs)


# -- the command, before Ray --------------------------------------------------------------------------


def assert_refused_without_ray(result, *named: str, store: Path | None = None):
    code, out, err = result
    assert code == 2, err
    lines = [line for line in err.splitlines() if line.startswith("error: ")]
    assert len(lines) == 1 and "Traceback" not in err and out == "", err
    for name in named:
        assert name in lines[0], f"{name!r} not named in: {lines[0]}"
    if store is not None:
        assert not any((store / kind).exists() for kind in ("decoder", "policy", "evaluation", "report"))
        assert not (store / ".staging").exists() or not list((store / ".staging").iterdir())
    assert "ray" not in sys.modules or not sys.modules["ray"].is_initialized()
    children = [p for p in Path("/proc").iterdir() if p.name.isdigit() and _parent(p) == str(__import__("os").getpid())]
    ray_children = [p for p in children if b"ray" in _cmdline(p)]  # other tests' workers may live on in this process
    assert not ray_children, f"Ray processes left running: {ray_children}"


def _cmdline(proc: Path) -> bytes:
    try:
        return (proc / "cmdline").read_bytes()
    except OSError:  # gone meanwhile
        return b""


def _parent(proc: Path) -> str | None:
    try:
        return (proc / "stat").read_text().rsplit(")", 1)[1].split()[1]
    except OSError:
        return None


def test_sweep_bad_input(cli, cohort12, tmp_path):
    store, _ = cohort12
    root = store.root
    bad = tmp_path / "bad.toml"
    assert_refused_without_ray(cli("sweep", "--preset", "huge", "--store", root), "--preset", store=root)
    assert_refused_without_ray(cli("sweep", "--store", root), "--preset", "--protocol")
    assert_refused_without_ray(cli("sweep", "--protocol", tmp_path / "none.toml", "--store", root), "none.toml", "no such file")
    bad.write_text("this is = not toml [")
    assert_refused_without_ray(cli("sweep", "--protocol", bad, "--store", root), str(bad), "not valid TOML", store=root)
    bad.write_text(MINIMAL.replace("seeds = [0]", "seeds = []"))
    assert_refused_without_ray(cli("sweep", "--protocol", bad, "--store", root), str(bad), "'seeds'", store=root)
    bad.write_text(MINIMAL.replace("w_hf = [0.1]", "w_hf = [-1.0]"))
    assert_refused_without_ray(cli("sweep", "--protocol", bad, "--store", root), str(bad), "w_hf", store=root)
    bad.write_text(MINIMAL.replace('ids = ["1"]', 'ids = ["99"]'))
    assert_refused_without_ray(cli("sweep", "--protocol", bad, "--store", root), str(bad), "'subjects.ids'", "'99'", store=root)
    assert_refused_without_ray(cli("sweep", "--preset", "smoke", "--store", root, "--cpus-per-run", "0"), "--cpus-per-run")
    assert_refused_without_ray(cli("sweep", "--preset", "smoke", "--store", tmp_path / "empty"), "--epochs", "no matching epochs")


@pytest.mark.skipif(__import__("importlib").util.find_spec("torch") is None, reason="needs torch")
def test_sweep_refuses_gpus_without_a_gpu_and_unreachable_addresses(cli, cohort12):
    import torch

    store, _ = cohort12
    bad_listed = ("sweep", "--preset", "thesis", "--store", store.root)
    if not torch.cuda.is_available():
        assert_refused_without_ray(cli(*bad_listed, "--gpus-per-run", "1"), "--gpus-per-run 1", "no GPU", store=store.root)
    assert_refused_without_ray(cli(*bad_listed, "--address", "127.0.0.1:1"), "--address 127.0.0.1:1", "nothing answers", store=store.root)
    assert_refused_without_ray(cli(*bad_listed, "--address", "ray://127.0.0.1:1"), "--address ray://127.0.0.1:1", store=store.root)
    assert_refused_without_ray(cli(*bad_listed, "--address", "no-port"), "--address must be auto, HOST:PORT", store=store.root)


def test_dry_run_before_the_decoder_says_the_subjects_wait_for_it(cli, cohort12):
    store, epochs = cohort12
    code, out, err = cli("sweep", "--preset", "lite", "--store", store.root, "--dry-run")
    assert code == 0 and out == "", err
    assert "chosen once decoder" in err and "<median>" in err
    plan = plans.make_plan(load_preset("lite"), store, epochs)
    assert err.count("│ pending ") == len(plan.nodes) == 52 and "│ cached " not in err
    assert err.count("(unknown)") == len([n for n in plan.nodes if n.key is None]) == 3 * 3 * 2 * 2 + 1
    assert f"{plan.pending_cpu_hours:.2f} CPU-h pending" in " ".join(err.split())
    for node in plan.nodes:
        assert node.key is None or node.key[:12] in err
    assert not (store.root / "decoder").exists()


def test_a_protocol_without_rlihf_needs_no_eeg(tmp_path):
    text = MINIMAL.replace('[subjects]\nselect = "listed"\nids = ["1"]\n', "").replace('[[conditions]]\nreward = "rlihf"\nw_hf = [0.1]\n', "")
    protocol = parse(text, "lab.toml")
    store = Store(tmp_path / "empty")
    assert plans.resolve_epochs(store, None, protocol) is None
    plan = plans.make_plan(protocol, store, None)
    assert [n.kind for n in plan.nodes] == ["policy", "evaluation", "report"] and all(n.key for n in plan.nodes)
    with pytest.raises(BadInput, match="needs an epoch set"):
        plans.make_plan(parse(MINIMAL, "lab.toml"), store, None)


def test_a_worker_that_cannot_see_the_store_refuses_in_one_sentence(tmp_path):
    from rlihf_cli.sweep.engine import PROBES, StoreNotShared, check_store_visible

    (tmp_path / PROBES).mkdir()
    (tmp_path / PROBES / "here").write_text("x")
    check_store_visible(tmp_path, "here")
    with pytest.raises(StoreNotShared) as caught:
        check_store_visible(tmp_path, "driver-1234")
    message = str(caught.value)
    assert str(tmp_path) in message and "shared filesystem mounted at the same path on every node" in message
    assert isinstance(caught.value, BadInput) and message.count(". ") == 0 and message.endswith(".")


def test_progress_rows_fold_each_evaluation_into_its_run_and_count_the_cpu_hours_left(tmp_path):
    import io

    from rich.console import Console

    from rlihf_cli.sweep.engine import Outcome
    from rlihf_cli.sweep.live import LogLines

    text = MINIMAL.replace('[subjects]\nselect = "listed"\nids = ["1"]\n', "").replace('reward = "rlihf"\nw_hf = [0.1]', 'reward = "dense"')
    plan = plans.make_plan(parse(text, "lab.toml"), Store(tmp_path), None)
    sparse, sparse_eval, dense, dense_eval, report = plan.nodes
    outcome = Outcome(plan, {sparse.id: "done", sparse_eval.id: "queued", dense.id: "queued", dense_eval.id: "waiting", report.id: "waiting"})
    outcome.results[sparse.id] = {"key": sparse.key, "summary": {}}
    board = {sparse_eval.id: {"attempt": 1, "done": 50.0, "total": 200.0, "unit": "steps", "started_at": 100.0, "done_at_start": 0.0, "at": 110.0},
             dense.id: {"attempt": 2, "done": 150.0, "total": 200.0, "unit": "steps", "started_at": 100.0, "done_at_start": 100.0, "at": 105.0}}
    lines = io.StringIO()
    view = LogLines(Store(tmp_path), Console(file=lines, width=200), clock=lambda: 0.0)
    view.update(outcome, board, [(dense.id, "start", "attempt 2, pid 7 on node-b"), (dense.id, "note", "resuming from the checkpoint at step 100")])
    rows = {row.node.id: row for row in view.status.rows(outcome)}
    assert set(rows) == {sparse.id, dense.id, report.id}  # evaluations fold into their runs
    assert (rows[sparse.id].state, rows[sparse.id].step, rows[sparse.id].rate, rows[sparse.id].eta) == ("evaluating", "eval 50/200", "5.0", "0:00:30")
    assert (rows[dense.id].state, rows[dense.id].step, rows[dense.id].rate, rows[dense.id].eta) == ("retrying", "150/200", "10.0", "0:00:05")
    total, left = view.status.cpu_hours(outcome)
    assert total * 3600 == pytest.approx(sum(n.cpu_s for n in plan.nodes))  # nothing cached, failed or skipped
    assert left * 3600 == pytest.approx(sparse_eval.cpu_s * 0.75 + dense.cpu_s * 0.25 + dense_eval.cpu_s + report.cpu_s)
    printed = lines.getvalue()
    assert "retried after its worker was lost (attempt 2, pid 7 on node-b)" in printed
    assert "resuming from the checkpoint at step 100" in printed
    assert "run sparse seed 0: evaluating, eval 50/200 steps, 5.0 steps/s, eta 0:00:30" in printed
    assert printed.count("sweep: 1 done, 1 running, 1 retrying, 2 waiting") == 1
