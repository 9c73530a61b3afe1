"""The thesis's figures as PNG files (matplotlib, no display needed).

Fig. 4: evaluation return per subject, RLIHF (each feedback weight run for the subject)
against the sparse and dense baselines, mean over seeds with the spread shaded. Fig. 5:
decoder accuracy per subject, pretraining (held-out fold) against online (during RLIHF
training), per decoder and epoch set, with the LDA baseline. Fig. 6: return curves for each
feedback weight. Beyond the thesis: the feedback weights on one subject (Fig. 8), and each
subject's decoder accuracy beside its policies' Late success (Fig. 9). Expert and random
levels are drawn where they were evaluated. A figure without data says so on its face
instead of being left out.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from rlihf_cli.report.results import Run

COLOURS = {"RL sparse": "tab:gray", "RL dense": "tab:blue"}
WEIGHT_COLOURS = ("tab:orange", "tab:red", "tab:purple", "tab:green", "tab:brown", "tab:pink", "tab:olive", "tab:cyan")


def weight_colour(runs: list[Run], w_hf: float) -> str:
    """One colour per feedback weight, the same in every figure of a report."""
    weights = sorted({r.w_hf for r in runs if r.reward == "rlihf"})
    return WEIGHT_COLOURS[weights.index(w_hf) % len(WEIGHT_COLOURS)]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _band(ax, runs: list[Run], label: str, colour: str | None = None) -> None:
    """Mean over runs of the unified return per evaluation step, with ± std shaded."""
    curves = [r.curve() for r in runs]
    steps = sorted({int(step) for run_steps, _ in curves for step in run_steps})
    table = np.full((len(curves), len(steps)), np.nan)
    for i, (s, v) in enumerate(curves):
        for step, value in zip(s, v):
            table[i, steps.index(int(step))] = value
    mean, std = np.nanmean(table, axis=0), np.nanstd(table, axis=0)
    line = ax.plot(np.array(steps) / 1000, mean, label=f"{label} (n={len(runs)})", color=colour)[0]
    ax.fill_between(np.array(steps) / 1000, mean - std, mean + std, alpha=0.2, color=line.get_color())


def _references(ax, runs: list[Run]) -> None:
    for name, style in (("expert", "--"), ("random", ":")):
        levels = [v for r in runs if r.condition == name for v in r.curve()[1]]
        if levels:
            ax.axhline(float(np.mean(levels)), linestyle=style, color="black", linewidth=1, label=name)


def _empty(ax, message: str) -> None:
    ax.text(0.5, 0.5, message, ha="center", va="center", transform=ax.transAxes)
    ax.set_xticks([])
    ax.set_yticks([])


def return_curves_per_subject(runs: list[Run], path: Path) -> Path:
    """Fig. 4."""
    plt = _pyplot()
    subjects = sorted({r.subject for r in runs if r.reward == "rlihf" and r.subject is not None})
    cols = min(4, max(1, len(subjects)))
    rows = max(1, math.ceil(len(subjects) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.8 * rows), squeeze=False, sharey=True)
    for ax in axes.ravel()[len(subjects):]:
        ax.axis("off")
    if not subjects:
        _empty(axes[0, 0], "no RLIHF runs evaluated yet")
    for ax, subject in zip(axes.ravel(), subjects):
        for condition in ("RL sparse", "RL dense"):
            baseline = [r for r in runs if r.condition == condition]
            if baseline:
                _band(ax, baseline, condition, COLOURS[condition])
        mine = [r for r in runs if r.reward == "rlihf" and r.subject == subject]
        for w in sorted({r.w_hf for r in mine}):
            _band(ax, [r for r in mine if r.w_hf == w], f"RLIHF w_hf = {w:g}", weight_colour(runs, w))
        _references(ax, runs)
        ax.set_title(f"subject {subject}")
        ax.set_xlabel("training steps (k)")
    axes[0, 0].set_ylabel("unified return")
    if subjects:
        for ax in axes.ravel()[:len(subjects)]:
            ax.legend(fontsize=6)
    fig.suptitle("Evaluation return (mean ± std over seeds)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def decoder_accuracy(rows: list[dict], path: Path) -> Path:
    """Fig. 5: per subject, the held-out accuracy of its fold and the online accuracy during RLIHF
    training, one pair of bars per feedback source (decoder and replayed epoch set), the LDA
    baseline as markers. ``rows``: :func:`results.decoder_accuracy_rows`."""
    plt = _pyplot()
    sources = sorted({(r["decoder"], r["epochs"]) for r in rows})
    subjects = sorted({r["subject"] for r in rows})
    fig, ax = plt.subplots(figsize=(min(18, max(6, 0.5 * len(subjects) * max(1, len(sources)) + 4)), 3.4))
    if not rows:
        _empty(ax, "no RLIHF run evaluated yet")
    else:
        x = np.arange(len(subjects))
        width = 0.8 / (2 * len(sources))
        palette = plt.get_cmap("tab20")
        for j, (decoder, epochs) in enumerate(sources):
            at = {r["subject"]: r for r in rows if (r["decoder"], r["epochs"]) == (decoder, epochs)}
            value = lambda name: [at[s][name] if s in at and at[s][name] is not None else np.nan for s in subjects]  # noqa: E731
            suffix = f", decoder {decoder[:8]} / epochs {epochs[:8]}" if len(sources) > 1 else ""
            left = x - 0.4 + width * (2 * j + 0.5)
            ax.bar(left, value("held_out_accuracy"), width, color=palette(2 * j + 1), label=f"held-out fold{suffix}")
            ax.bar(left + width, value("online_accuracy"), width, color=palette(2 * j), label=f"online, RLIHF training{suffix}")
            ax.plot(left, value("lda_accuracy"), "k_", markersize=10, label="LDA baseline" if j == 0 else None)
        ax.axhline(0.5, color="gray", linewidth=0.8, linestyle=":")
        ax.set_xticks(x, subjects)
        ax.set_xlabel("subject")
        ax.set_ylabel("accuracy")
        ax.set_ylim(0, 1.02)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set_title("ErrP decoding accuracy: held-out fold vs online replay")
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")  # the legend stands right of the axes
    plt.close(fig)
    return path


def feedback_weight_curves(runs: list[Run], path: Path) -> Path:
    """Fig. 6: RLIHF return curves per w_hf (over subjects and seeds) with the baselines."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.6))
    weights = sorted({r.w_hf for r in runs if r.reward == "rlihf"})
    if not weights and not any(r.condition in COLOURS for r in runs):
        _empty(ax, "no training runs evaluated yet")
    for condition in ("RL sparse", "RL dense"):
        baseline = [r for r in runs if r.condition == condition]
        if baseline:
            _band(ax, baseline, condition, COLOURS[condition])
    for w in weights:
        members = [r for r in runs if r.reward == "rlihf" and r.w_hf == w]
        _band(ax, members, f"RLIHF w_hf = {w:g}, {len({r.subject for r in members})} subject(s)", weight_colour(runs, w))
    _references(ax, runs)
    ax.set_xlabel("training steps (k)")
    ax.set_ylabel("unified return")
    ax.set_title("Effect of the feedback weight")
    if ax.lines:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def feedback_weight_one_subject(runs: list[Run], subject: str | None, late: tuple[int, int], path: Path) -> Path:
    """Fig. 8: the feedback weights compared on one subject: return curves per w_hf with the
    baselines (left), and each run's Late success (right, one dot per run, the IQM as a bar),
    so that the weights are compared on the same person's feedback."""
    from rlihf_cli.report.robust import iqm
    from rlihf_cli.report.stats import run_phase_values

    plt = _pyplot()
    fig, (curves, late_ax) = plt.subplots(1, 2, figsize=(10, 3.6), gridspec_kw={"width_ratios": [3, 2]})
    mine = [r for r in runs if r.reward == "rlihf" and r.subject == subject]
    if subject is None:
        _empty(curves, "no RLIHF runs evaluated yet")
        _empty(late_ax, "")
    else:
        groups = [(c, [r for r in runs if r.condition == c], COLOURS[c]) for c in COLOURS if any(r.condition == c for r in runs)]
        groups += [(f"w_hf = {w:g}", [r for r in mine if r.w_hf == w], weight_colour(runs, w)) for w in sorted({r.w_hf for r in mine})]
        for label, members, colour in groups:
            _band(curves, members, label, colour)
        _references(curves, runs)
        curves.set_xlabel("training steps (k)")
        curves.set_ylabel("unified return")
        curves.legend(fontsize=7)
        phases = (("Late", *late),)
        for i, (label, members, colour) in enumerate(groups):
            values = [v["Late"] for r in members for v in [run_phase_values(r.rows, "success", phases)] if "Late" in v]
            if values:
                jitter = np.linspace(-0.15, 0.15, len(values)) if len(values) > 1 else np.zeros(1)
                late_ax.scatter(i + jitter, values, color=colour, s=18, zorder=3)
                late_ax.hlines(float(iqm(values)), i - 0.3, i + 0.3, color=colour, linewidth=2)
        late_ax.set_xticks(range(len(groups)), [f"{label}\n(n={len(m)})" for label, m, _ in groups], fontsize=7)
        late_ax.set_ylim(-0.05, 1.05)
        late_ax.set_ylabel("Late success rate")
        late_ax.set_title("Late success per run (bar: IQM)", fontsize=9)
    fig.suptitle(f"Feedback weight on subject {subject}" if subject is not None else "Feedback weight on one subject")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def decoder_vs_success(points: list[dict], correlations: dict[str, str], runs: list[Run], path: Path) -> Path:
    """Fig. 9: each RLIHF run's Late success against the held-out balanced accuracy of the fold that
    gave its feedback (small dots), each subject's mean (large markers), one colour per feedback
    weight; ``points``: :func:`results.decoder_success_points`; ``correlations``: condition -> its
    rank correlation in words, for the legend."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    if not points:
        _empty(ax, "no RLIHF run with decoder metrics evaluated yet")
    for condition in sorted({p["condition"] for p in points}):
        mine = [p for p in points if p["condition"] == condition]
        w = next(r.w_hf for r in runs if r.condition == condition)
        colour = weight_colour(runs, w)
        ax.scatter([p["held_out_balanced_accuracy"] for p in mine], [p["late_success"] for p in mine], color=colour, s=14, alpha=0.6)
        subjects = sorted({p["subject"] for p in mine})
        xs = [next(p["held_out_balanced_accuracy"] for p in mine if p["subject"] == s) for s in subjects]
        ys = [float(np.mean([p["late_success"] for p in mine if p["subject"] == s])) for s in subjects]
        ax.scatter(xs, ys, color=colour, s=70, marker="D", edgecolor="black", label=f"{condition}: {correlations.get(condition, '')}")
        for s, x, y in zip(subjects, xs, ys):
            ax.annotate(s, (x, y), textcoords="offset points", xytext=(5, 4), fontsize=7)
    if points:
        ax.axvline(0.5, color="gray", linewidth=0.8, linestyle=":")
        ax.set_xlim(min(0.45, min(p["held_out_balanced_accuracy"] for p in points) - 0.02), 1.0)
        ax.set_ylim(-0.05, 1.05)
        ax.legend(fontsize=6, loc="upper left")
    ax.set_xlabel("held-out balanced accuracy of the subject's fold")
    ax.set_ylabel("Late success rate")
    ax.set_title("Decoder accuracy and policy success (dots: runs, diamonds: subjects)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def trajectories_top_view(runs: list[Run], boxes, goal_xy, goal_radius: float, path: Path) -> Path:
    """Fig. 7 (beyond the thesis): the end-effector paths seen from above, one rollout of the last
    checkpoint per condition, against the ideal path, the obstacles and the goal."""
    plt = _pyplot()
    from matplotlib.patches import Circle, Rectangle

    fig, ax = plt.subplots(figsize=(5.2, 5.2))
    for box in boxes:
        ax.add_patch(Rectangle(box.lo[:2], box.hi[0] - box.lo[0], box.hi[1] - box.lo[1], color="tab:brown", alpha=0.5))
        ax.annotate(box.name, box.centre[:2], ha="center", va="center", fontsize=7)
    ax.add_patch(Circle(goal_xy, goal_radius, color="gray", alpha=0.4))
    shown = set()
    ideal_drawn = False
    for run in sorted(runs, key=lambda r: r.condition):
        if run.condition in shown or not run.rows:
            continue
        shown.add(run.condition)
        last = max(r["step"] for r in run.rows)
        eef, ideal = run.evaluation.trajectory(last, 0)
        if not ideal_drawn:
            ax.plot(ideal[:, 0], ideal[:, 1], "k--", linewidth=1.2, label="ideal path")
            ideal_drawn = True
        ax.plot(eef[:, 0], eef[:, 1], linewidth=1, label=f"{run.condition} @ {last / 1000:g}k" if last else run.condition)
    if not shown:
        _empty(ax, "no evaluations yet")
    ax.set_aspect("equal")
    ax.set_xlim(-0.4, 0.4)
    ax.set_ylim(-0.4, 0.4)
    ax.set_xlabel("x (m, away from the robot)")
    ax.set_ylabel("y (m)")
    ax.set_title("End-effector paths, top view (rollout 0)")
    if shown:
        ax.legend(fontsize=6, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
