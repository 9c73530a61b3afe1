"""The thesis's own results, as data, so that the report can print them beside ours.

Every number here is copied from ``seed/thesis.tex``; each constant names the table or
passage it comes from. The thesis reports its phase table as mean ± std over its runs
(five seeds per reward setting and participant) and gives no return numbers in a table (its
returns are only drawn, in Figs. 4 and 6), so the return column has no thesis value.
"""

from __future__ import annotations

SOURCE = "thesis.tex, Table \\ref{tab:table} (Chapter 'Results and Discussion')"
"""Where :data:`PHASE_TABLE` comes from."""

THESIS_STEPS = 150_000
"""Steps per run: "each policy was trained for 150 episodes (150,000 timesteps)" (Sec. 'Performance Evaluation')."""
THESIS_SUBJECTS = 12
THESIS_SEEDS = 5
"""'each experiment was repeated using five different random seeds for each reward setting and participant' (same section)."""

RLIHF_W_HF = 0.1
"""The feedback weight of the table's "RLIHF (ours)" rows: the thesis's default (its w_hf ablation
calls 0.1 "(default)", and the table's commented-out caption names "human feedback (w_hf=0.1)")."""

PHASE_TABLE: dict[tuple[str, str, str], tuple[float, float]] = {
    # (phase, method, metric) -> (mean, std); method "RLIHF" is the thesis's RLIHF at RLIHF_W_HF
    ("Early", "RL sparse", "success"): (0.00, 0.00), ("Early", "RL sparse", "path_efficiency"): (0.36, 0.20), ("Early", "RL sparse", "path_deviation"): (0.74, 0.26),
    ("Early", "RL dense", "success"): (0.06, 0.18), ("Early", "RL dense", "path_efficiency"): (0.60, 0.31), ("Early", "RL dense", "path_deviation"): (0.50, 0.32),
    ("Early", "RLIHF", "success"): (0.02, 0.12), ("Early", "RLIHF", "path_efficiency"): (0.59, 0.29), ("Early", "RLIHF", "path_deviation"): (0.48, 0.20),
    ("Mid", "RL sparse", "success"): (0.01, 0.05), ("Mid", "RL sparse", "path_efficiency"): (0.48, 0.28), ("Mid", "RL sparse", "path_deviation"): (0.53, 0.21),
    ("Mid", "RL dense", "success"): (0.25, 0.41), ("Mid", "RL dense", "path_efficiency"): (0.71, 0.27), ("Mid", "RL dense", "path_deviation"): (0.40, 0.14),
    ("Mid", "RLIHF", "success"): (0.17, 0.30), ("Mid", "RLIHF", "path_efficiency"): (0.57, 0.23), ("Mid", "RLIHF", "path_deviation"): (0.45, 0.19),
    ("Late", "RL sparse", "success"): (0.00, 0.00), ("Late", "RL sparse", "path_efficiency"): (0.60, 0.29), ("Late", "RL sparse", "path_deviation"): (0.52, 0.17),
    ("Late", "RL dense", "success"): (0.54, 0.45), ("Late", "RL dense", "path_efficiency"): (0.74, 0.24), ("Late", "RL dense", "path_deviation"): (0.43, 0.07),
    ("Late", "RLIHF", "success"): (0.39, 0.39), ("Late", "RLIHF", "path_efficiency"): (0.59, 0.21), ("Late", "RLIHF", "path_deviation"): (0.45, 0.10),
}

CLAIMS: dict[str, str] = {
    # finding -> the thesis's words for it, and where they stand
    "above_sparse": "\"RLIHF agents achieved significantly higher success rates than sparse agents across all phases\" (discussion of Table \\ref{tab:table})",
    "close_to_dense": "\"[RLIHF agents] exhibited success rates comparable to dense agents in the Mid and Late phases\" (discussion of Table \\ref{tab:table})",
    "closer_to_path": "\"RLIHF agents maintained closer adherence to the ideal paths than sparse agents\" (discussion of Table \\ref{tab:table})",
    "weight_07_best": "\"setting w_hf = 0.7 led to the strongest learning outcomes, with the highest overall returns in the Late phase\" (Conclusion; Fig. \\ref{fig:fig6})",
    "every_subject": "\"The RLIHF agent consistently outperforms the sparse reward baseline\" across 12 subjects (caption of Fig. \\ref{fig:fig4})",
    "decoder_vs_success": "\"higher decoding accuracy generally correlates with improved RLIHF return\" (caption of Fig. \\ref{fig:fig5})",
}

BEST_W_HF = 0.7
"""The feedback weight the thesis found best (its Fig. 6 ablation of 0.1, 0.4 and 0.7)."""


def thesis_cell(phase: str, condition: str, metric: str, w_hf: float | None = None) -> tuple[float, float] | None:
    """The thesis's (mean, std) for one of our table cells, or None where it reports none.

    An RLIHF row of any weight gets the thesis's RLIHF row (its default weight); the report
    marks the rows whose weight differs."""
    method = "RLIHF" if w_hf is not None else condition
    return PHASE_TABLE.get((phase, method, metric))
