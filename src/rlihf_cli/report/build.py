"""`rlihf report`: the phase table, the comparisons and the figures, as a Markdown and an HTML page.

Collects the evaluations in the store (or the named ones) with their policies and the
decoders behind them, and writes a ``Report`` artefact that a researcher can read on its
own: what was run (conditions, subjects, seeds, steps, budget, package versions, artefact
keys), the thesis's phase table, RLIHF against each baseline with tests and intervals,
and Figs. 4-6. Works on partial results: what is missing is listed as missing.
"""

from __future__ import annotations

import base64
import csv
import html
import math
import shutil
from pathlib import Path

from rlihf_cli.artefacts import Decoder, Report
from rlihf_cli.errors import BadInput
from rlihf_cli.report import figures
from rlihf_cli.report.results import MAIN_W_HF, TABLE_METRICS, check_comparable, collect_runs, comparisons, condition_name, find_evaluations, phase_table
from rlihf_cli.report.stats import MIN_RUNS, phases_for
from rlihf_cli.sim.env import TaskConfig
from rlihf_cli.sim.scene import make_task, obstacle_boxes
from rlihf_cli.store import Store, package_versions

THESIS_STEPS = 150_000
FIGURES = {"fig4_return_per_subject.png": "Fig. 4: evaluation return per subject",
           "fig5_decoder_accuracy.png": "Fig. 5: decoder accuracy, pretraining vs online",
           "fig6_feedback_weight.png": "Fig. 6: effect of the feedback weight",
           "fig7_trajectories.png": "End-effector paths seen from above, against the ideal path and the obstacles"}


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


def build(store: Store, evaluation_keys: list[str] | None, staging: Path) -> dict:
    runs = sorted(collect_runs(store, evaluation_keys), key=lambda r: (r.is_reference, r.condition, str(r.subject), r.seed or 0))
    if not runs:
        raise BadInput(f"store '{store.root}' has no evaluations; run `rlihf evaluate` first.")
    check_comparable(runs)
    trained = [r for r in runs if not r.is_reference]
    main = condition_name("rlihf", MAIN_W_HF)
    conditions = ["RL sparse", "RL dense", main]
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
                 str(len(r.rows)), r.policy.key[:12] if r.policy else "–", r.evaluation.key[:12]] for r in runs]
    run_header = ["condition", "subject", "seed", "steps", "checkpoints", "rollouts", "policy", "evaluation"]

    # the phase table, in thirds of the budget (the thesis's 0-50k, 50k-100k, 100k-150k at 150k steps)
    phases = phases_for(max(steps) if steps else THESIS_STEPS)
    table = phase_table(runs, conditions, phases)
    table_header = ["phase", "method"] + [label for _, label in TABLE_METRICS]
    table_rows = []
    for phase, _, _ in phases:
        for condition in conditions:
            cells = [table[(phase, condition, m)] for m, _ in TABLE_METRICS]
            table_rows.append([phase, condition] + [f"{c.mean:.3f} ± {c.std:.3f} (n={c.n})" if c else "missing" for c in cells])
    with open(staging / Report.TABLE, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["phase", "method", *(f"{m}_{s}" for m, _ in TABLE_METRICS for s in ("mean", "std", "n"))])
        for phase, _, _ in phases:
            for condition in conditions:
                cells = [table[(phase, condition, m)] for m, _ in TABLE_METRICS]
                writer.writerow([phase, condition, *(x for c in cells for x in ((c.mean, c.std, c.n) if c else ("", "", 0)))])

    # the comparisons
    tests = comparisons(runs, ["RL sparse", "RL dense"], main, phases)
    test_header = ["phase", "metric", "RLIHF vs", "n", "difference", "Welch t", "p", "Mann-Whitney U", "p", "Hedges g", "95 % CI", "note"]
    test_rows = []
    for (phase, metric, other), c in tests.items():
        if c is None:
            test_rows.append([phase, metric, other, "–", "–", "–", "–", "–", "–", "–", "–", "missing condition"])
            continue
        test_rows.append([phase, metric, other, f"{c.n_a} vs {c.n_b}", _fmt(c.mean_difference), _fmt(c.welch_t, 2), _fmt(c.welch_p, 4),
                          _fmt(c.mann_whitney_u, 1), _fmt(c.mann_whitney_p, 4), _fmt(c.hedges_g, 2),
                          f"[{_fmt(c.ci_low)}, {_fmt(c.ci_high)}]" if c.ci_low is not None else "–", c.note])
    with open(staging / Report.TESTS, "w", newline="") as fh:
        csv.writer(fh).writerows([test_header, *test_rows])

    # the figures
    decoder_keys = sorted({r.policy.manifest["inputs"]["decoder"] for r in trained if "decoder" in r.policy.manifest["inputs"]})
    decoder_metrics = Decoder.resolve(store, decoder_keys[0]).metrics() if decoder_keys else []
    figures.return_curves_per_subject(runs, staging / "fig4_return_per_subject.png")
    figures.decoder_accuracy(runs, decoder_metrics, staging / "fig5_decoder_accuracy.png")
    figures.feedback_weight_curves(runs, staging / "fig6_feedback_weight.png")
    task = TaskConfig.from_dict(trained[0].policy.config["task"]) if trained else TaskConfig()
    scene = make_task(task.scene)
    try:
        boxes = obstacle_boxes(scene)
    finally:
        scene.close()
    figures.trajectories_top_view(runs, boxes, task.scene.goal_xy, task.scene.goal_radius, staging / "fig7_trajectories.png")

    versions = package_versions()
    sections = [
        ("What was run", [budget_note,
                          f"Conditions present: {', '.join(present)}." + (f" Missing: {', '.join(missing)}." if missing else ""),
                          f"Subjects: {', '.join(sorted({str(r.subject) for r in trained if r.subject})) or '–'}; seeds: {', '.join(sorted({str(r.seed) for r in trained})) or '–'}.",
                          "Versions: " + ", ".join(f"{k} {v}" for k, v in versions.items() if v),
                          ("table", run_header, run_rows)]),
        ("Phase table", ["Mean ± std over runs (subject × seed) of each run's mean over its evaluation points in the phase ("
                         + ", ".join(f"{name} {lo}-{hi}" for name, lo, hi in phases)
                         + " steps: thirds of the budget, as in the thesis); each point is the mean over its rollouts. "
                         "Path efficiency is ideal / executed path length, so a policy that hardly moves scores far above 1: read it with the success rate.",
                         ("table", table_header, table_rows)]),
        ("RLIHF against the baselines", [f"Two-sided tests on the runs' phase values; Hedges' g and the bootstrap interval are for "
                                         f"RLIHF minus the baseline. With fewer than {MIN_RUNS} runs on a side the tests are only indicative.",
                                         ("table", test_header, test_rows)]),
        ("Figures", [("figure", name, caption) for name, caption in FIGURES.items()]),
    ]
    _write_markdown(staging / Report.MARKDOWN, sections, decoder_keys)
    _write_html(staging / Report.HTML, sections, staging)
    return {"runs": len(trained), "references": len(runs) - len(trained), "conditions": present, "missing": missing, "phases": phases,
            "steps": steps, "evaluations": sorted(r.evaluation.key for r in runs)}


def _write_markdown(path: Path, sections, decoder_keys: list[str]) -> None:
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
    if decoder_keys:
        out += [f"Decoder: {', '.join(decoder_keys)}.", ""]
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


def identity(evaluation_keys: list[str]) -> tuple[dict, dict[str, str]]:
    """The config and inputs that name the Report of these evaluations (``rlihf sweep`` plans with them too)."""
    inputs = {f"evaluation_{i:03d}": k for i, k in enumerate(sorted(evaluation_keys))}
    return {"phases": "thirds of the budget", "main_w_hf": MAIN_W_HF}, inputs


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
