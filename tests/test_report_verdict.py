"""The verdict, the robust table and the figures follow the numbers: hand-made runs with known answers, no training."""

from __future__ import annotations

import itertools
import math
import os
import re
from pathlib import Path
from types import SimpleNamespace

import pytest

from rlihf_cli.report.results import Run
from rlihf_cli.report.stats import phases_for
from rlihf_cli.report.thesis_numbers import PHASE_TABLE
from rlihf_cli.report.verdict import rank_correlation, verdict

PHASES = phases_for(300)
DECODER, EPOCHS = "d" * 64, "e" * 64


def _run(reward, seed=0, subject=None, w_hf=None, success=0.0, ret=0.0, deviation=0.3, steps=300, checkpoints=(300,)):
    """One evaluated run, the same values at each checkpoint (by default a single Late one)."""
    key = f"{reward}{w_hf}{subject}{seed}".ljust(64, "0")
    inputs = {"decoder": DECODER, "epochs": EPOCHS} if reward == "rlihf" else {}
    policy = SimpleNamespace(key=key, config={"steps": steps, "reward": reward}, manifest={"inputs": inputs}, feedback=None)
    summary = {"reward": reward, "w_hf": w_hf, "subject": subject, "seed": seed, "policy": key}
    rows = [{"step": step, "rollout": 0, "success": success, "return_unified": ret * step / steps, "path_efficiency": 0.5,
             "path_deviation": deviation} for step in checkpoints]
    return Run(SimpleNamespace(key="v" + key[1:], config={}, summary=summary), policy, rows)


def _runs(reward, values, subjects=(None,), w_hf=None, field="success", **fixed):
    """Runs of one condition: ``values`` per subject, one run (seed) per value."""
    return [_run(reward, seed, s, w_hf, **{field: v}, **fixed) for s in subjects for seed, v in enumerate(values)]


def _finding(result, name, condition=None):
    found = [f for f in result["findings"] if f["name"] == name and (condition is None or f["condition"] == condition)]
    assert len(found) == 1, found
    return found[0]


RLIHF_07 = "RLIHF (w_hf = 0.7)"
GOOD = [0.6, 0.8, 1.0]


def test_rlihf_well_above_sparse_and_level_with_dense_is_reproduced():
    spread = [0.2, 0.4, 0.6, 0.8, 1.0]
    runs = (_runs("sparse", [0.0, 0.0, 0.0], deviation=0.6) + _runs("dense", spread * 3)
            + _runs("rlihf", spread, ("03", "05", "07", "09"), 0.7, deviation=0.2))
    result = verdict(runs, [], PHASES)
    above = _finding(result, "above_sparse")
    assert above["status"] == "reproduced" and above["evidence"]["improvement"]["value"] == 1.0
    assert "is above sparse in Late success" in above["text"] and "n = 20 vs 3" in above["text"]
    level = _finding(result, "close_to_dense")
    assert level["status"] == "reproduced" and "is level with dense" in level["text"] and level["evidence"]["improvement"]["value"] == 0.5
    assert _finding(result, "closer_to_path")["status"] == "reproduced"  # lower deviation is the better one
    every = _finding(result, "every_subject")
    assert every["status"] == "reproduced" and "4 of the thesis's 12" in every["text"]
    assert result["below_thesis_budget"] and "below the thesis's 150000 steps" in result["paragraph"]
    assert result["runs"] == {"RL sparse": 3, "RL dense": 15, RLIHF_07: 20}
    few_dense = verdict(_runs("dense", GOOD) + _runs("rlihf", GOOD, ("03", "05", "09"), 0.7), [], PHASES)
    assert _finding(few_dense, "close_to_dense")["status"] == "undecided"  # same values, but 3 dense runs cannot say how close
    above_dense = verdict(_runs("dense", [0.6] * 3) + _runs("rlihf", GOOD, ("03", "05", "09"), 0.7), [], PHASES)
    assert "is above dense" in _finding(above_dense, "close_to_dense")["text"]


def test_rlihf_no_better_than_sparse_says_so():
    runs = _runs("sparse", [0.0, 0.0, 0.0]) + _runs("dense", [0.6, 0.8, 1.0]) + _runs("rlihf", [0.0, 0.0, 0.0], ("05",), 0.7)
    result = verdict(runs, [], PHASES)
    above = _finding(result, "above_sparse")
    assert above["status"] == "not reproduced" and "RLIHF (w_hf = 0.7) is not above sparse here" in above["text"]
    assert "Not reproduced: RLIHF (w_hf = 0.7) is not above sparse here" in result["paragraph"]
    assert _finding(result, "close_to_dense")["status"] == "not reproduced"
    assert "Dense is above RLIHF (w_hf = 0.7)" in _finding(result, "close_to_dense")["text"]
    assert re.search(r"Reproduced: .*above sparse", result["paragraph"]) is None


def test_sparse_above_rlihf_is_named():
    runs = _runs("sparse", [0.8, 0.9, 1.0]) + _runs("rlihf", [0.0, 0.1, 0.2], ("05",), 0.7)
    text = _finding(verdict(runs, [], PHASES), "above_sparse")["text"]
    assert "is not above sparse here in Late success; sparse is above it: P(RLIHF > sparse) = 0.00 [0.00, 0.00]" in text


def test_too_few_runs_and_wide_intervals_are_not_read_as_results():
    few = verdict(_runs("sparse", [0.0, 0.0]) + _runs("rlihf", GOOD, ("05",), 0.7), [], PHASES)
    assert _finding(few, "above_sparse")["status"] == "too few runs"
    assert "Too few runs (fewer than 3 a side, or too few subjects): Too few runs to say whether RLIHF (w_hf = 0.7) is above sparse" in few["paragraph"]
    wide = verdict(_runs("sparse", [0.0, 1.0, 0.0, 1.0]) + _runs("rlihf", [0.0, 1.0, 0.0, 1.0], ("05",), 0.7), [], PHASES)
    assert _finding(wide, "above_sparse")["status"] == "undecided"
    missing = verdict(_runs("rlihf", GOOD, ("05",), 0.7), [], PHASES)
    assert _finding(missing, "above_sparse")["status"] == "missing" and _finding(missing, "above_sparse")["text"] == (
        "No runs of RL sparse: whether RLIHF (w_hf = 0.7) is above sparse in Late success cannot be measured.")
    nothing = verdict(_runs("sparse", [0.0] * 3), [], PHASES)  # no RLIHF: the thesis's default weight is missing
    assert _finding(nothing, "above_sparse", "RLIHF (w_hf = 0.1)")["status"] == "missing"


def test_neither_rlihf_nor_dense_succeeding_is_not_closeness():
    runs = _runs("dense", [0.0] * 3) + _runs("rlihf", [0.0] * 3, ("05",), 0.7)
    found = _finding(verdict(runs, [], PHASES), "close_to_dense")
    assert found["status"] == "undecided" and "says nothing" in found["text"]


def test_weight_07_best_compares_weights_on_the_subjects_run_at_both():
    low = _runs("rlihf", [1.0, 2.0, 3.0], ("05",), 0.1, field="ret")
    high = _runs("rlihf", [10.0, 11.0, 12.0], ("05", "09"), 0.7, field="ret")
    best = _finding(verdict(low + high, [], PHASES), "weight_07_best")
    assert best["status"] == "reproduced" and best["evidence"]["against"]["RLIHF (w_hf = 0.1)"]["subjects"] == ["05"]
    assert best["evidence"]["against"]["RLIHF (w_hf = 0.1)"]["improvement"]["n_x"] == 3  # subject 09 left out: no 0.1 run there
    worse = _runs("rlihf", [0.0, 0.5, 1.0], ("05",), 0.7, field="ret") + _runs("rlihf", [5.0, 6.0, 7.0], ("05",), 0.4, field="ret")
    assert _finding(verdict(low + worse, [], PHASES), "weight_07_best")["status"] == "not reproduced"
    apart = _runs("rlihf", [1.0, 2.0, 3.0], ("01",), 0.1, field="ret") + _runs("rlihf", [9.0] * 3, ("05",), 0.7, field="ret")
    assert _finding(verdict(apart, [], PHASES), "weight_07_best")["status"] == "missing"
    assert _finding(verdict(high, [], PHASES), "weight_07_best")["status"] == "missing"  # one weight only


def test_every_subject_names_the_subject_that_fails():
    runs = _runs("sparse", [0.0] * 3) + _runs("rlihf", GOOD, ("03", "05"), 0.7) + _runs("rlihf", [0.0] * 3, ("09",), 0.7)
    found = _finding(verdict(runs, [], PHASES), "every_subject")
    assert found["status"] == "not reproduced"
    assert "reproduced for subjects 03, 05; not reproduced for subject 09" in found["text"]
    assert found["evidence"]["subjects"]["09"]["improvement"]["n_x"] == 3


def _accuracy(subjects_to_accuracy):
    return [{"decoder": DECODER, "epochs": EPOCHS, "subject": s, "held_out_balanced_accuracy": a} for s, a in subjects_to_accuracy.items()]


def test_decoder_accuracy_against_success_needs_enough_subjects():
    subjects = ("01", "02", "03", "04", "05")
    runs = [r for i, s in enumerate(subjects) for r in _runs("rlihf", [0.1 * i, 0.1 * i + 0.05], (s,), 0.7)]
    rising = _accuracy({s: 0.55 + 0.05 * i for i, s in enumerate(subjects)})
    found = _finding(verdict(runs, rising, PHASES), "decoder_vs_success")
    assert found["status"] == "reproduced" and found["evidence"]["spearman_rho"] == pytest.approx(1.0)
    assert found["evidence"]["p"] == pytest.approx(2 / math.factorial(5)) and found["evidence"]["exact"]
    three = [r for r in runs if r.subject in subjects[:3]]
    found = _finding(verdict(three, rising, PHASES), "decoder_vs_success")
    assert found["status"] == "too few runs" and "even a perfect rank order has p = 0.333" in found["text"]
    assert _finding(verdict(runs[:4], rising, PHASES), "decoder_vs_success")["status"] == "too few runs"  # 2 subjects


def test_rank_correlation_p_counts_every_pairing():
    x, y = [0.6, 0.7, 0.75, 0.8, 0.9], [0.1, 0.3, 0.2, 0.5, 0.4]
    rho, p, exact = rank_correlation(x, y)
    from scipy import stats

    null = [stats.spearmanr(x, perm).statistic for perm in itertools.permutations(y)]
    assert exact and rho == pytest.approx(stats.spearmanr(x, y).statistic)
    assert p == pytest.approx(sum(abs(r) >= abs(rho) - 1e-12 for r in null) / len(null))


def test_thesis_numbers_are_the_thesis_table():
    """The Late row as the issue quotes it; the whole table against thesis.tex where it can be found."""
    late = {(m, k): PHASE_TABLE[("Late", m, k)] for m in ("RL sparse", "RL dense", "RLIHF") for k in ("success", "path_efficiency", "path_deviation")}
    assert [late[(m, "success")] for m in ("RL sparse", "RL dense", "RLIHF")] == [(0.0, 0.0), (0.54, 0.45), (0.39, 0.39)]
    assert [late[(m, "path_efficiency")][0] for m in ("RL sparse", "RL dense", "RLIHF")] == [0.60, 0.74, 0.59]
    assert [late[(m, "path_deviation")][0] for m in ("RL sparse", "RL dense", "RLIHF")] == [0.52, 0.43, 0.45]
    # the thesis lies in the shared folder beside the checkout (as in CI), or where RLIHF_THESIS_TEX says
    beside = Path(__file__).resolve().parents[2] / "shared" / "seed" / "thesis.tex"
    tex = Path(os.environ.get("RLIHF_THESIS_TEX", beside))
    if not tex.is_file():
        pytest.skip("no thesis.tex beside the checkout; set RLIHF_THESIS_TEX to check the whole table")
    body = tex.read_text().split("\\label{tab:table}")[0].split("\\begin{tabular}")[-1].split("\\bottomrule")[0]
    parsed = {}
    for block in body.split("\\midrule")[1:]:  # the header, then one block per phase; the phase is named on one of its rows
        rows = [[c.strip() for c in line.strip().rstrip("\\").split("&")] for line in block.splitlines() if "±" in line]
        (phase,) = {cells[0] for cells in rows if cells[0]}
        for cells in rows:
            method = "RLIHF" if cells[1].startswith("RLIHF") else cells[1]
            for metric, cell in zip(("success", "path_efficiency", "path_deviation"), cells[2:]):
                parsed[(phase, method, metric)] = tuple(float(x) for x in cell.split("±"))
    assert parsed == PHASE_TABLE


def test_phase_table_iqm_resamples_rlihf_runs_within_their_subject():
    from scipy import stats

    from rlihf_cli.report.results import phase_table

    values = {"03": [0.0, 0.1, 0.2, 0.3], "05": [0.5, 0.6, 0.7, 0.8], "09": [0.9, 1.0, 1.0, 1.0]}
    runs = [r for s, v in values.items() for r in _runs("rlihf", v, (s,), 0.7)] + _runs("sparse", [0.0, 0.0, 0.5])
    table = phase_table(runs, ["RL sparse", RLIHF_07], PHASES)
    cell = table[("Late", RLIHF_07, "success")]
    pooled = [x for v in values.values() for x in v]
    assert cell.n == 12 and cell.iqm.strata == 3 and cell.iqm.value == pytest.approx(stats.trim_mean(pooled, 0.25))
    assert cell.mean == pytest.approx(sum(pooled) / 12)
    # every resample keeps four runs of each subject: the spread between subjects does not widen the interval
    from rlihf_cli.report.robust import iqm_interval

    unstratified = iqm_interval(pooled)
    assert cell.iqm.low <= cell.iqm.value <= cell.iqm.high
    assert cell.iqm.high - cell.iqm.low < 0.5 * (unstratified.high - unstratified.low)
    assert table[("Late", "RL sparse", "success")].iqm.value == pytest.approx(0.5 / 3)  # 3 runs: nothing trimmed
    assert table[("Early", RLIHF_07, "success")] is None  # no checkpoint in the phase


def test_figures_draw_many_runs_and_compare_weights_on_the_subject_run_at_most(tmp_path):
    from matplotlib.image import imread

    from rlihf_cli.report import figures
    from rlihf_cli.report.results import decoder_success_points, weight_comparison_subject

    steps = (100, 200, 300)
    runs = (_runs("sparse", [0.0] * 3, checkpoints=steps) + _runs("dense", GOOD, checkpoints=steps, ret=5.0)
            + _runs("rlihf", GOOD, ("03", "05", "09"), 0.7, checkpoints=steps, ret=4.0)
            + _runs("rlihf", [0.2, 0.3, 0.1], ("05",), 0.1, checkpoints=steps, ret=2.0))
    assert weight_comparison_subject(runs) == "05"
    accuracy = _accuracy({"03": 0.62, "05": 0.71, "09": 0.83})
    points = decoder_success_points(runs, accuracy, "Late", PHASES)
    assert len(points) == 12 and {p["held_out_balanced_accuracy"] for p in points if p["subject"] == "09"} == {0.83}
    made = [figures.return_curves_per_subject(runs, tmp_path / "fig4.png"), figures.feedback_weight_curves(runs, tmp_path / "fig6.png"),
            figures.feedback_weight_one_subject(runs, "05", PHASES[-1][1:], tmp_path / "fig8.png"),
            figures.decoder_vs_success(points, {RLIHF_07: "rho = 0.50"}, runs, tmp_path / "fig9.png")]
    for path in made:
        assert imread(path)[..., :3].std() > 0.05
    empty = figures.feedback_weight_one_subject([], None, (200, 300), tmp_path / "empty.png")
    assert imread(empty)[..., :3].std() > 0.0  # says so on its face
