"""`rlihf report`: the verdict, the phase table, the statistics and the figures, as a Markdown and an HTML page.

Collects the evaluations in the store (or the named ones) with their policies and the
decoders behind them, and writes a ``Report`` artefact that a researcher can read on its
own: a verdict on the thesis's findings generated from the numbers (also ``verdict.json``),
what was run (conditions, subjects, seeds, steps, budget, package versions, artefact keys),
the thesis's phase table with the thesis's numbers beside ours, the robust statistics
(IQM with stratified bootstrap intervals, probability of improvement), the classical tests,
and Figs. 4-9. Works on partial results: what is missing is listed as missing.
"""

from __future__ import annotations

import base64
import csv
import html
import json
import math
import shutil
from pathlib import Path

from rlihf_cli.artefacts import Decoder, Report
from rlihf_cli.errors import BadInput
from rlihf_cli.report import figures
from rlihf_cli.report.results import (
    BASELINES, DECODER_ACCURACY_COLUMNS, DECODER_SUCCESS_COLUMNS, HIGHER_IS_BETTER, TABLE_METRICS, check_comparable, collect_runs, comparisons,
    decoder_accuracy_rows, decoder_success_points, feedback_sources, find_evaluations, improvements, match_references, phase_table,
    rlihf_conditions, table_conditions, weight_comparison_subject,
)
from rlihf_cli.report.robust import LEVEL, RESAMPLES, SEED, WIDE
from rlihf_cli.report.stats import MIN_RUNS, phases_for
from rlihf_cli.report.thesis_numbers import RLIHF_W_HF, SOURCE, THESIS_STEPS, thesis_cell
from rlihf_cli.report.verdict import verdict as make_verdict
from rlihf_cli.sim.env import TaskConfig
from rlihf_cli.sim.scene import make_task, obstacle_boxes
from rlihf_cli.store import Store, package_versions

DECODER_ACCURACY = "decoder_accuracy.csv"
IMPROVEMENT = "probability_of_improvement.csv"
DECODER_SUCCESS = "decoder_vs_success.csv"
VERDICT = "verdict.json"
CONTENTS = 4
"""What a report holds, in its key: raised when that changes, so that older reports are built anew."""
FIG5_CAPTION = (
    "Fig. 5: decoder accuracy per subject. Held-out fold: the accuracy, on all of the subject's recorded epochs, of the "
    "leave-one-subject-out fold trained without that subject (the fold that gives the subject's feedback). Online: during "
    "RLIHF training, the share of control steps on which that fold's judgement (p_error >= 0.5) matched the simulated "
    "observer's label, where each step replays one of the subject's recorded epochs of the labelled class (mean over the "
    "subject's runs). Online accuracy therefore scores the same fold on the same held-out recordings, redrawn in the class "
    "mix the policy's behaviour produced, not on new EEG; its balanced form is in decoder_accuracy.csv. One pair of bars per "
    "decoder and replayed epoch set; markers: the LDA baseline on the same folds."
)
FIGURES = {"fig4_return_per_subject.png": "Fig. 4: evaluation return per subject, each feedback weight run for the subject against the baselines",
           "fig5_decoder_accuracy.png": FIG5_CAPTION,
           "fig6_feedback_weight.png": "Fig. 6: effect of the feedback weight, each weight pooled over the subjects it was run for",
           "fig8_feedback_weight_one_subject.png": "Fig. 8: the feedback weights on one subject (the one run at the most weights): "
                                                   "return curves, and each run's Late success with the IQM",
           "fig9_decoder_vs_success.png": "Fig. 9: held-out balanced accuracy of each RLIHF subject's fold beside its policies' "
                                          "Late success (dots: runs; diamonds: the subject's mean), with Spearman's rank correlation over subjects",
           "fig7_trajectories.png": "End-effector paths seen from above, against the ideal path and the obstacles"}
HOW_TO_READ = (
    "How to read it: each run (one policy: condition, subject, seed) gives one value per phase, the mean over its "
    "evaluation points in the phase, each point the mean over its rollouts. Ours: mean ± std over the runs, the thesis's "
    "form, with n the number of runs; thesis: the thesis's Table (tab:table), copied from thesis.tex "
    "(report/thesis_numbers.py), which reports no return. The thesis's RLIHF row is its default w_hf = "
    f"{RLIHF_W_HF:g}; beside RLIHF rows of another weight its numbers are marked †. Path efficiency is ideal / executed "
    "path length, so a policy that hardly moves scores far above 1: read it with the success rate."
)


def _fmt(value, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return f"{value:.{digits}f}"


def _markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def _html_table(header: list[str], rows: list[list[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _interval(e) -> str:
    return f"{e.value:.3f} [{e.low:.3f}, {e.high:.3f}]"


def _mean_std(cell, digits: int = 3) -> str:
    return f"{cell.mean:.{digits}f} ± {cell.std:.{digits}f}" if cell else "missing"


def _is_other_weight(condition: str, runs) -> bool:
    return any(r.condition == condition and r.w_hf is not None and r.w_hf != RLIHF_W_HF for r in runs)


def _thesis_text(phase: str, condition: str, metric: str, runs) -> str:
    rlihf = condition not in BASELINES
    cell = thesis_cell(phase, condition, metric, RLIHF_W_HF if rlihf else None)
    if cell is None:
        return "–"
    return f"{cell[0]:.2f} ± {cell[1]:.2f}" + (" †" if rlihf and _is_other_weight(condition, runs) else "")


def _n_text(cells) -> str:
    counts = sorted({c.n for c in cells if c})
    return "/".join(map(str, counts)) if counts else "0"


def _improvement_note(p) -> str:
    if p is None:
        return "missing condition"
    return f"too few runs (fewer than {MIN_RUNS} a side)" if p.too_few else "undecided: the interval spans most of the range" if p.undecided else ""


def _improvement_text(p) -> str:
    """P [CI], marked * for too few runs and ? for an interval too wide to read."""
    if p is None:
        return "missing"
    return f"{p.value:.2f} [{p.low:.2f}, {p.high:.2f}]" + (" *" if p.too_few else " ?" if p.undecided else "")


def _write_csv(path: Path, header, rows) -> None:
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        writer.writerows(rows)


def build(store: Store, evaluation_keys: list[str] | None, staging: Path) -> dict:
    runs = sorted(collect_runs(store, evaluation_keys), key=lambda r: (r.is_reference, r.condition, str(r.subject), r.seed or 0))
    if not runs:
        raise BadInput(f"store '{store.root}' has no evaluations; run `rlihf evaluate` first.")
    runs, left_out = match_references(runs)
    check_comparable(runs)
    trained = [r for r in runs if not r.is_reference]
    conditions = table_conditions(runs)
    present = sorted({r.condition for r in runs}, key=lambda c: (c not in conditions, c))
    missing = [c for c in conditions if c not in present]

    # what was run
    steps = sorted({r.policy.config["steps"] for r in trained})
    budget_note = (
        f"Training budget: {', '.join(map(str, steps))} steps per run"
        + (f" — below the thesis protocol of {THESIS_STEPS} steps; these numbers do not reproduce the thesis." if steps and max(steps) < THESIS_STEPS else ".")
        if steps else "No trained policy evaluated yet."
    )
    run_rows = [[r.condition, str(r.subject or "–"), str(r.seed if r.seed is not None else "–"),
                 str(r.policy.config["steps"]) if r.policy else "–", str(len({x["step"] for x in r.rows})),
                 str(len(r.rows)), r.policy.key[:12] if r.policy else "–", r.evaluation.key[:12],
                 r.inputs.get("decoder", "–")[:12], r.inputs.get("epochs", "–")[:12]] for r in runs]
    run_header = ["condition", "subject", "seed", "steps", "checkpoints", "rollouts", "policy", "evaluation", "decoder", "epoch set"]

    # the phase table, in thirds of the budget (the thesis's 0-50k, 50k-100k, 100k-150k at 150k steps), the thesis's numbers beside ours
    phases = phases_for(max(steps) if steps else THESIS_STEPS)
    table = phase_table(runs, conditions, phases)
    table_header = ["phase", "method", "n"] + [h for metric, label in TABLE_METRICS
                                               for h in ([label, "thesis"] if metric != "return_unified" else [label])]
    table_rows, iqm_rows, few = [], [], {}
    for phase, _, _ in phases:
        for condition in conditions:
            cells = [table[(phase, condition, m)] for m, _ in TABLE_METRICS]
            row = [phase, condition, _n_text(cells)]
            for (metric, _), cell in zip(TABLE_METRICS, cells):
                row += [_mean_std(cell, 2 if metric == "return_unified" else 3)] + ([] if metric == "return_unified" else [_thesis_text(phase, condition, metric, runs)])
            table_rows.append(row)
            first = next((c for c in cells if c), None)
            iqm_rows.append([phase, condition, f"{first.n} ({first.iqm.strata} subject{'s' if first.iqm.strata != 1 else ''})" if first and condition not in BASELINES
                             else _n_text(cells)] + [_interval(c.iqm) if c else "missing" for c in cells])
            if first is None or first.n < MIN_RUNS:
                few.setdefault(condition, []).append(f"{phase} (n = {first.n if first else 0})")
    _write_csv(staging / Report.TABLE,
               ["phase", "method", *(f"{m}_{s}" for m, _ in TABLE_METRICS for s in ("mean", "std", "n", "iqm", "iqm_low", "iqm_high", "thesis_mean", "thesis_std"))],
               [[phase, condition, *(x for m, _ in TABLE_METRICS for c in [table[(phase, condition, m)]]
                                     for t in [thesis_cell(phase, condition, m, RLIHF_W_HF if condition not in BASELINES else None)]
                                     for x in ((c.mean, c.std, c.n, c.iqm.value, c.iqm.low, c.iqm.high) if c else ("", "", 0, "", "", "")) + (t or ("", "")))]
                for phase, _, _ in phases for condition in conditions])
    iqm_header = ["phase", "method", "n"] + [f"{label}: IQM [95 % CI]" for _, label in TABLE_METRICS]
    few_note = (f"Too few runs to conclude (fewer than {MIN_RUNS}): " + "; ".join(f"{c} in {', '.join(p)}" for c, p in few.items()) + "."
                if few else f"Every cell holds at least {MIN_RUNS} runs.")

    # the probability of improvement, every RLIHF weight against each baseline
    poi = improvements(runs, phases)
    poi_header = ["phase", "comparison", "n"] + [dict(TABLE_METRICS)[m] + ("" if HIGHER_IS_BETTER[m] else " (lower is better)") for m, _ in TABLE_METRICS]
    poi_rows, poi_csv = [], []
    for phase, _, _ in phases:
        for rlihf in rlihf_conditions(runs):
            for other in BASELINES:
                cells = [poi[(phase, m, rlihf, other)] for m, _ in TABLE_METRICS]
                sizes = sorted({f"{p.n_x} vs {p.n_y}" for p in cells if p})
                poi_rows.append([phase, f"{rlihf} vs {other}", "/".join(sizes) or "missing"] + [_improvement_text(p) for p in cells])
                poi_csv += [[phase, m, rlihf, other, *((p.value, p.low, p.high, p.n_x, p.n_y) if p else ("", "", "", 0, 0)), _improvement_note(p)]
                            for (m, _), p in zip(TABLE_METRICS, cells)]
    _write_csv(staging / IMPROVEMENT, ["phase", "metric", "rlihf", "baseline", "p_improvement", "ci_low", "ci_high", "n_rlihf", "n_baseline", "note"], poi_csv)

    # the classical tests, kept beside: every RLIHF weight against each baseline
    test_header = ["phase", "metric", "RLIHF", "vs", "n", "difference", "Welch t", "p", "Mann-Whitney U", "p", "Hedges g", "95 % CI", "note"]
    test_rows = []
    for rlihf in rlihf_conditions(runs) or [conditions[-1]]:
        for (phase, metric, other), c in comparisons(runs, list(BASELINES), rlihf, phases).items():
            if c is None:
                test_rows.append([phase, metric, rlihf, other, "–", "–", "–", "–", "–", "–", "–", "–", "missing condition"])
                continue
            test_rows.append([phase, metric, rlihf, other, f"{c.n_a} vs {c.n_b}", _fmt(c.mean_difference), _fmt(c.welch_t, 2), _fmt(c.welch_p, 4),
                              _fmt(c.mann_whitney_u, 1), _fmt(c.mann_whitney_p, 4), _fmt(c.hedges_g, 2),
                              f"[{_fmt(c.ci_low)}, {_fmt(c.ci_high)}]" if c.ci_low is not None else "–", c.note])
    _write_csv(staging / Report.TESTS, test_header, test_rows)

    # the decoders behind the RLIHF runs, every one of them (Fig. 5), and their accuracy beside the policies' success (Fig. 9)
    sources = feedback_sources(runs)
    metrics_of = {decoder: Decoder.resolve(store, decoder).metrics() for decoder in sorted({d for d, _ in sources})}
    accuracy = decoder_accuracy_rows(runs, metrics_of)
    with open(staging / DECODER_ACCURACY, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=DECODER_ACCURACY_COLUMNS)
        writer.writeheader()
        writer.writerows(accuracy)
    accuracy_header = ["decoder", "epoch set", "subject", "held-out fold", "held-out balanced", "LDA", "online", "online balanced", "runs"]
    accuracy_rows = [[r["decoder"][:12], r["epochs"][:12], r["subject"], _fmt(r["held_out_accuracy"]), _fmt(r["held_out_balanced_accuracy"]),
                      _fmt(r["lda_accuracy"]), _fmt(r["online_accuracy"]), _fmt(r["online_balanced_accuracy"]), str(r["online_runs"])] for r in accuracy]
    points = decoder_success_points(runs, accuracy, phases[-1][0], phases)
    with open(staging / DECODER_SUCCESS, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=DECODER_SUCCESS_COLUMNS)
        writer.writeheader()
        writer.writerows(points)

    # the verdict, from the numbers
    judged = make_verdict(runs, accuracy, phases)
    (staging / VERDICT).write_text(json.dumps(judged, indent=2, sort_keys=True) + "\n")
    correlations = {f["condition"]: (f"rho = {f['evidence']['spearman_rho']:.2f}, p = {f['evidence']['p']:.3f}, "
                                     f"{f['evidence']['n']} subjects" if "spearman_rho" in f["evidence"] else f["status"])
                    for f in judged["findings"] if f["name"] == "decoder_vs_success"}

    # the figures
    figures.return_curves_per_subject(runs, staging / "fig4_return_per_subject.png")
    figures.decoder_accuracy(accuracy, staging / "fig5_decoder_accuracy.png")
    figures.feedback_weight_curves(runs, staging / "fig6_feedback_weight.png")
    figures.feedback_weight_one_subject(runs, weight_comparison_subject(runs), phases[-1][1:], staging / "fig8_feedback_weight_one_subject.png")
    figures.decoder_vs_success(points, correlations, runs, staging / "fig9_decoder_vs_success.png")
    task = TaskConfig.from_dict(trained[0].policy.config["task"]) if trained else TaskConfig()
    scene = make_task(task.scene)
    try:
        boxes = obstacle_boxes(scene)
    finally:
        scene.close()
    figures.trajectories_top_view(runs, boxes, task.scene.goal_xy, task.scene.goal_radius, staging / "fig7_trajectories.png")

    versions = package_versions()
    phase_text = ", ".join(f"{name} {lo}-{hi}" for name, lo, hi in phases)
    sections = [
        ("Verdict", [judged["paragraph"],
                     f"Each finding is judged in the {judged['phase']} phase by fixed rules on the probability of improvement and its "
                     f"interval (see below and {VERDICT}, which holds every finding with its numbers and the thesis's words for it)."]),
        ("What was run", [budget_note,
                          f"Conditions present: {', '.join(present)}." + (f" Missing: {', '.join(missing)}." if missing else ""),
                          f"Subjects: {', '.join(sorted({str(r.subject) for r in trained if r.subject})) or '–'}; seeds: {', '.join(sorted({str(r.seed) for r in trained})) or '–'}.",
                          "Versions: " + ", ".join(f"{k} {v}" for k, v in versions.items() if v),
                          *([f"Left out: {', '.join(f'{r.condition} evaluation {r.evaluation.key[:12]}' for r in left_out)}, "
                             "evaluated in another task than the policies'."] if left_out else []),
                          ("table", run_header, run_rows)]),
        ("Phase table", [f"Phases {phase_text} steps: thirds of the budget, as in the thesis. " + HOW_TO_READ + f" Source of the thesis's numbers: {SOURCE}.",
                         ("table", table_header, table_rows)]),
        ("Robust statistics", [
            "After Agarwal et al., 'Deep RL at the Edge of the Statistical Precipice' (NeurIPS 2021): the interquartile mean (IQM, "
            "the mean of the middle 50 % of the runs' phase values; for fewer than 4 runs the plain mean) with a stratified percentile "
            f"bootstrap {LEVEL:.0%} interval ({RESAMPLES} resamples, seed {SEED}; RLIHF runs resampled within their subject, the "
            "baselines' runs within their condition). n: runs (subjects).", few_note,
            ("table", iqm_header, iqm_rows),
            "Probability of improvement: the chance that a random RLIHF run does better than a random baseline run on the metric "
            "(ties count one half; the Mann-Whitney U statistic over n_x n_y), with the same stratified bootstrap on both sides "
            f"({IMPROVEMENT}). 0.5: no difference. ?: the interval holds 0.5 and is wider than {WIDE:g}, undecided; *: fewer than "
            f"{MIN_RUNS} runs a side, too few to conclude.",
            ("table", poi_header, poi_rows)]),
        ("Classical tests", [f"Two-sided tests on the runs' phase values; Hedges' g and the bootstrap interval are for "
                             f"RLIHF minus the baseline. With fewer than {MIN_RUNS} runs on a side the tests are only indicative.",
                             ("table", test_header, test_rows)]),
        ("Decoder accuracy", [("Per subject, for each decoder and epoch set the RLIHF runs took their feedback from "
                               f"(also {DECODER_ACCURACY}); the columns are Fig. 5's, see its caption. Fig. 9 sets the held-out "
                               f"balanced accuracy beside each run's Late success ({DECODER_SUCCESS}).") if accuracy else "No RLIHF run evaluated yet.",
                              *([("table", accuracy_header, accuracy_rows)] if accuracy else [])]),
        ("Figures", [("figure", name, caption) for name, caption in FIGURES.items()]),
    ]
    _write_markdown(staging / Report.MARKDOWN, sections)
    _write_html(staging / Report.HTML, sections, staging)
    return {"runs": len(trained), "references": len(runs) - len(trained), "conditions": present, "missing": missing, "phases": phases,
            "steps": steps, "evaluations": sorted(r.evaluation.key for r in runs), "left_out": sorted(r.evaluation.key for r in left_out),
            "feedback_sources": [{"decoder": d, "epochs": e} for d, e in sources],
            "verdict": [{"finding": f["name"], "condition": f["condition"], "status": f["status"]} for f in judged["findings"]]}


def _write_markdown(path: Path, sections) -> None:
    out = ["# rlihf report", ""]
    for title, items in sections:
        out += [f"## {title}", ""]
        for item in items:
            if isinstance(item, str):
                out += [item, ""]
            elif item[0] == "table":
                out += [_markdown_table(item[1], item[2]), ""]
            else:
                out += [f"![{item[2]}]({item[1]})", "", f"*{item[2]}*", ""]
    path.write_text("\n".join(out))


def _write_html(path: Path, sections, staging: Path) -> None:
    style = "body{font-family:sans-serif;max-width:1100px;margin:2em auto}table{border-collapse:collapse;font-size:0.85em}td,th{border:1px solid #ccc;padding:3px 6px}"
    out = [f"<!doctype html><html><head><meta charset='utf-8'><title>rlihf report</title><style>{style}</style></head><body><h1>rlihf report</h1>"]
    for title, items in sections:
        out.append(f"<h2>{html.escape(title)}</h2>")
        for item in items:
            if isinstance(item, str):
                out.append(f"<p>{html.escape(item)}</p>")
            elif item[0] == "table":
                out.append(_html_table(item[1], item[2]))
            else:
                data = base64.b64encode((staging / item[1]).read_bytes()).decode()
                out.append(f"<figure><img src='data:image/png;base64,{data}' style='max-width:100%'><figcaption>{html.escape(item[2])}</figcaption></figure>")
    out.append("</body></html>")
    path.write_text("\n".join(out))


def _key_config() -> dict:
    """What, beside the evaluations, decides a report's contents."""
    return {"phases": "thirds of the budget", "rlihf": "every feedback weight present", "contents": CONTENTS,
            "statistics": {"resamples": RESAMPLES, "seed": SEED, "level": LEVEL, "min_runs": MIN_RUNS, "wide_interval": WIDE}}


def identity(evaluation_keys: list[str]) -> tuple[dict, dict[str, str]]:
    """The config and inputs that name the Report of these evaluations (``rlihf sweep`` plans with them too)."""
    inputs = {f"evaluation_{i:03d}": k for i, k in enumerate(sorted(evaluation_keys))}
    return _key_config(), inputs


def run(store: Store, evaluation_keys: list[str] | None = None, out: Path | None = None) -> Report:
    """Build (or reuse) the report for these evaluations and copy it to ``out``."""
    keys = sorted(e.key for e in find_evaluations(store, evaluation_keys))
    if not keys:
        raise BadInput(f"store '{store.root}' has no evaluations; run `rlihf evaluate` first.")
    directory, reused = store.produce(Report.kind, Report.schema_version, *identity(keys),
                                      lambda staging, work: build(store, keys, staging))
    report = Report.load(directory, reused)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        for name in report.files():
            shutil.copyfile(directory / name, out / name)
    return report
