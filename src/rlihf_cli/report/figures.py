"""The thesis's figures as PNG files (matplotlib, no display needed).

Fig. 4: evaluation return per subject, RLIHF against the sparse and dense baselines, mean
over seeds with the spread shaded. Fig. 5: decoder accuracy per subject, pretraining
(held-out fold) against online (during RLIHF training), per decoder and epoch set, with the
LDA baseline. Fig. 6: return curves for each feedback weight. Expert and random levels are
drawn where they were evaluated. A figure without data says so on its face instead of being
left out.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from rlihf_cli.report.results import MAIN_W_HF, Run, condition_name

COLOURS = {"RL sparse": "tab:gray", "RL dense": "tab:blue"}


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
    main = condition_name("rlihf", MAIN_W_HF)
    subjects = sorted({r.subject for r in runs if r.condition == main})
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
        _band(ax, [r for r in runs if r.condition == main and r.subject == subject], "RLIHF", "tab:orange")
        _references(ax, runs)
        ax.set_title(f"subject {subject}")
        ax.set_xlabel("training steps (k)")
    axes[0, 0].set_ylabel("unified return")
    if subjects:
        axes.ravel()[0].legend(fontsize=7)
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
        _band(ax, [r for r in runs if r.reward == "rlihf" and r.w_hf == w], f"RLIHF w_hf = {w:g}")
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
