"""The verdict: which of the thesis's findings the runs reproduce, decided by fixed rules on the
statistics, so that the report's answer follows the data and not the hopes of whoever runs it.

Each finding is judged in the Late phase (the end of training, where the thesis states its
results) by the probability of improvement P(X better than Y) and its stratified bootstrap
95 % interval (:mod:`robust`):

- reproduced: the interval lies above 0.5;
- not reproduced: it does not, and it is narrow enough to read (``robust.WIDE``): X is not
  better than Y here (and Y is better where the interval lies below 0.5);
- undecided: the interval holds 0.5 and spans most of the range;
- too few runs: fewer than ``MIN_RUNS`` runs on a side; missing: a side has no run.

"RLIHF close to dense" is reproduced when dense is not clearly above RLIHF (the interval of
P(RLIHF > dense) reaches 0.5), unless neither ever succeeds, which says nothing. The decoder
finding uses Spearman's rank correlation over subjects with an exact permutation p-value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rlihf_cli.report.results import (
    BASELINES, MAIN_W_HF, Run, condition_name, decoder_success_points, improvement, phase_samples, rlihf_conditions,
)
from rlihf_cli.report.robust import LEVEL, RESAMPLES, SEED, WIDE, Improvement
from rlihf_cli.report.stats import MIN_RUNS, PHASES
from rlihf_cli.report.thesis_numbers import BEST_W_HF, CLAIMS, THESIS_STEPS, THESIS_SUBJECTS

REPRODUCED, NOT_REPRODUCED, UNDECIDED, TOO_FEW, MISSING = "reproduced", "not reproduced", "undecided", "too few runs", "missing"
STATUSES = (REPRODUCED, NOT_REPRODUCED, UNDECIDED, TOO_FEW, MISSING)
PHASE = "Late"
ALPHA = 0.05
"""The significance level of the rank correlation."""


@dataclass
class Finding:
    name: str
    """Its key in :data:`thesis_numbers.CLAIMS`."""
    condition: str
    status: str
    text: str
    """One sentence that states the result and its numbers."""
    evidence: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"name": self.name, "thesis": CLAIMS[self.name], "condition": self.condition, "status": self.status,
                "text": self.text, "evidence": self.evidence}


def superiority(p: Improvement | None) -> str:
    """The status of "X is better than Y" from P(X better than Y)."""
    if p is None:
        return MISSING
    if p.too_few:
        return TOO_FEW
    if p.low > 0.5:
        return REPRODUCED
    return UNDECIDED if p.undecided else NOT_REPRODUCED


def combine(statuses: list[str]) -> str:
    """One status from its parts: any part not reproduced decides, all reproduced is reproduced,
    else the part that is undecided or has too few runs; parts without data count only if nothing else has."""
    known = [s for s in statuses if s != MISSING]
    if not known:
        return MISSING
    if NOT_REPRODUCED in known:
        return NOT_REPRODUCED
    if all(s == REPRODUCED for s in known):
        return REPRODUCED
    return UNDECIDED if UNDECIDED in known else TOO_FEW


def _sentence(text: str) -> str:
    return text[0].upper() + text[1:] + ("" if text.endswith(".") else ".")


def _missing_text(runs: list[Run], conditions: list[str], what: str) -> str:
    absent = [c for c in conditions if not any(r.condition == c for r in runs)]
    return _sentence(f"no runs of {', '.join(absent) or 'both conditions in the phase'}: {what} cannot be measured")


def better_than(runs: list[Run], rlihf: str, baseline: str, metric: str, name: str, phrases: dict[str, str], phases=PHASES) -> Finding:
    """A finding "RLIHF better than the baseline on metric": ``phrases`` give its wording per status, and
    "reverse" (the baseline better), "question" (what is asked) and "p" (the probability's name) besides."""
    p = improvement(runs, rlihf, baseline, metric, PHASE, phases)
    status = superiority(p)
    if status == MISSING:
        return Finding(name, rlihf, MISSING, _missing_text(runs, [rlihf, baseline], phrases["question"]))
    text = phrases[status] + ("; " + phrases["reverse"] if status == NOT_REPRODUCED and p.high < 0.5 else "")
    return Finding(name, rlihf, status, _sentence(f"{text}: {phrases['p']} = {p.text()}"), {"metric": metric, "phase": PHASE, "improvement": p.to_dict()})


def above_sparse(runs: list[Run], rlihf: str, phases=PHASES) -> Finding:
    return better_than(runs, rlihf, "RL sparse", "success", "above_sparse", {
        REPRODUCED: f"{rlihf} is above sparse in Late success", NOT_REPRODUCED: f"{rlihf} is not above sparse here in Late success",
        "reverse": "sparse is above it", UNDECIDED: f"whether {rlihf} is above sparse in Late success is undecided, the interval spans most of the range",
        TOO_FEW: f"too few runs to say whether {rlihf} is above sparse in Late success",
        "question": f"whether {rlihf} is above sparse in Late success", "p": "P(RLIHF > sparse)"}, phases)


def closer_to_path(runs: list[Run], rlihf: str, phases=PHASES) -> Finding:
    return better_than(runs, rlihf, "RL sparse", "path_deviation", "closer_to_path", {
        REPRODUCED: f"{rlihf} keeps closer to the ideal path than sparse (Late path deviation)",
        NOT_REPRODUCED: f"{rlihf} does not keep closer to the ideal path than sparse here (Late path deviation)",
        "reverse": "sparse keeps closer", UNDECIDED: f"whether {rlihf} keeps closer to the ideal path than sparse is undecided, the interval spans most of the range",
        TOO_FEW: f"too few runs to say whether {rlihf} keeps closer to the ideal path than sparse",
        "question": f"whether {rlihf} keeps closer to the ideal path than sparse", "p": "P(RLIHF closer than sparse)"}, phases)


def close_to_dense(runs: list[Run], rlihf: str, phases=PHASES) -> Finding:
    """Level with dense: dense not clearly above RLIHF in Late success, where either succeeds at all."""
    p = improvement(runs, rlihf, "RL dense", "success", PHASE, phases)
    if p is None:
        return Finding("close_to_dense", rlihf, MISSING, _missing_text(runs, [rlihf, "RL dense"], f"how close {rlihf} comes to dense"))
    evidence = {"metric": "success", "phase": PHASE, "improvement": p.to_dict()}
    values = [v for c in (rlihf, "RL dense") for v in phase_samples(runs, c, "success", PHASE, phases)[0]]
    if p.too_few:
        status, text = TOO_FEW, f"too few runs to say whether {rlihf} comes close to dense in Late success"
    elif not any(values):
        status, text = UNDECIDED, f"neither {rlihf} nor dense places the can in the Late phase, so being level with dense says nothing"
    elif p.high < 0.5:
        status, text = NOT_REPRODUCED, f"dense is above {rlihf} in Late success"
    elif p.undecided:
        status, text = UNDECIDED, f"how close {rlihf} comes to dense in Late success is undecided, the interval spans most of the range"
    else:
        status = REPRODUCED
        text = f"{rlihf} is above dense in Late success" if p.low > 0.5 else f"{rlihf} is level with dense in Late success (dense is not clearly above it)"
    return Finding("close_to_dense", rlihf, status, _sentence(f"{text}: P(RLIHF > dense) = {p.text()}"), evidence)


def _subjects(runs: list[Run], condition: str) -> list[str]:
    return sorted({r.subject for r in runs if r.condition == condition and r.subject is not None})


def weight_best(runs: list[Run], phases=PHASES) -> Finding:
    """w_hf = 0.7 above every other weight in Late return, on the subjects run at both."""
    best = condition_name("rlihf", BEST_W_HF)
    others = [c for c in rlihf_conditions(runs) if c != best]
    if best not in rlihf_conditions(runs) or not others:
        return Finding("weight_07_best", best, MISSING, _sentence(
            f"no RLIHF runs at w_hf = {BEST_W_HF:g} and at another weight: the feedback weights cannot be compared"))
    parts, statuses, evidence = [], [], {"metric": "return_unified", "phase": PHASE, "against": {}}
    for other in others:
        other_w = next(r.w_hf for r in runs if r.condition == other)
        shared = sorted(set(_subjects(runs, best)) & set(_subjects(runs, other)))
        p = improvement(runs, best, other, "return_unified", PHASE, phases, set(shared), set(shared)) if shared else None
        statuses.append(superiority(p))
        evidence["against"][other] = {"subjects": shared, "status": statuses[-1], "improvement": p.to_dict() if p else None}
        on = f"subject{'s' if len(shared) > 1 else ''} {', '.join(shared)}"
        parts.append(f"against w_hf = {other_w:g} on {on}: P({BEST_W_HF:g} > {other_w:g}) = {p.text()}, {statuses[-1]}" if p
                     else f"against w_hf = {other_w:g}: no subject run at both weights")
    status = combine(statuses)
    best_text = f"the feedback weight w_hf = {BEST_W_HF:g}"
    lead = {REPRODUCED: f"{best_text} gives the highest Late return", NOT_REPRODUCED: f"{best_text} does not give the highest Late return here",
            UNDECIDED: f"whether {best_text} gives the highest Late return is undecided",
            TOO_FEW: f"too few runs to say whether {best_text} gives the highest Late return",
            MISSING: f"no subject was run at w_hf = {BEST_W_HF:g} and another weight"}[status]
    return Finding("weight_07_best", best, status, _sentence(f"{lead} ({'; '.join(parts)})"), evidence)


def every_subject(runs: list[Run], rlihf: str, phases=PHASES) -> Finding:
    """RLIHF above sparse in Late success for each of its subjects on its own."""
    subjects = _subjects(runs, rlihf)
    per = {s: improvement(runs, rlihf, "RL sparse", "success", PHASE, phases, x_subjects={s}) for s in subjects}
    statuses = {s: superiority(p) for s, p in per.items()}
    status = combine(list(statuses.values()))
    if not subjects or status == MISSING:
        return Finding("every_subject", rlihf, MISSING, _missing_text(runs, [rlihf, "RL sparse"], f"{rlihf} per subject against sparse"))
    groups = {st: [s for s in subjects if statuses[s] == st] for st in STATUSES}
    detail = "; ".join(f"{st} for subject{'s' if len(groups[st]) > 1 else ''} {', '.join(groups[st])}" for st in STATUSES if groups[st])
    lead = {REPRODUCED: f"{rlihf} is above sparse in Late success for every subject run", NOT_REPRODUCED: f"{rlihf} is not above sparse for every subject here",
            UNDECIDED: f"whether {rlihf} is above sparse for every subject is undecided", TOO_FEW: f"too few runs per subject to say whether {rlihf} is above sparse for every subject"}[status]
    evidence = {"metric": "success", "phase": PHASE, "subjects": {s: {"status": statuses[s], "improvement": per[s].to_dict() if per[s] else None} for s in subjects}}
    return Finding("every_subject", rlihf, status, _sentence(f"{lead} ({len(subjects)} of the thesis's {THESIS_SUBJECTS}; {detail})"), evidence)


def rank_correlation(x, y) -> tuple[float, float, bool]:
    """Spearman's rho, its two-sided permutation p-value, and whether that p is exact (all pairings counted)."""
    from scipy import stats

    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    rho = float(stats.spearmanr(x, y).statistic)
    resamples = 9_999
    test = stats.permutation_test((x,), lambda a: stats.spearmanr(a, y).statistic, permutation_type="pairings",
                                  n_resamples=resamples, alternative="two-sided", random_state=SEED)
    return rho, float(test.pvalue), math.factorial(len(x)) <= resamples


def decoder_vs_success(runs: list[Run], rlihf: str, accuracy_rows: list[dict], phases=PHASES) -> Finding:
    """Does a worse decoder give a worse policy? The subjects' held-out balanced accuracy against their runs' mean Late success."""
    points: dict[str, tuple[float, list[float]]] = {}
    for p in decoder_success_points(runs, accuracy_rows, PHASE, phases):
        if p["condition"] == rlihf:
            points.setdefault(p["subject"], (p["held_out_balanced_accuracy"], []))[1].append(p["late_success"])
    members = [r for r in runs if r.condition == rlihf]
    subjects = sorted(points)
    evidence = {"phase": PHASE, "subjects": {s: {"balanced_accuracy": points[s][0], "late_success": float(np.mean(points[s][1])),
                                                  "runs": len(points[s][1])} for s in subjects}}
    n = len(subjects)
    what = f"whether a better decoder gives {rlihf} a higher Late success"
    if n < 3:
        return Finding("decoder_vs_success", rlihf, TOO_FEW if members else MISSING,
                       _sentence(f"too few subjects ({n}) to say {what}; a rank correlation needs at least 3"), evidence)
    accuracy = [points[s][0] for s in subjects]
    success = [float(np.mean(points[s][1])) for s in subjects]
    if len(set(accuracy)) == 1 or len(set(success)) == 1:
        return Finding("decoder_vs_success", rlihf, UNDECIDED, _sentence(
            f"{what} is undecided: the {n} subjects' {'decoders' if len(set(accuracy)) == 1 else 'policies'} do not differ"), evidence)
    rho, p, exact = rank_correlation(accuracy, success)
    evidence |= {"spearman_rho": rho, "p": p, "exact": exact, "n": n}
    numbers = f"Spearman rho = {rho:.2f} over {n} subjects, {'exact ' if exact else ''}permutation p = {p:.3f}"
    smallest = 2 / math.factorial(n)  # a perfect rank order, either way, of n distinct values
    if smallest > ALPHA:
        return Finding("decoder_vs_success", rlihf, TOO_FEW, _sentence(
            f"too few subjects to say {what} ({numbers}; with {n} subjects even a perfect rank order has p = {smallest:.3f})"), evidence)
    if p < ALPHA:
        status = REPRODUCED if rho > 0 else NOT_REPRODUCED
        text = f"a better decoder goes with a {'higher' if rho > 0 else 'lower'} Late success of {rlihf}"
    else:
        status, text = UNDECIDED, f"no clear rank correlation between decoder accuracy and the Late success of {rlihf}"
    return Finding("decoder_vs_success", rlihf, status, _sentence(f"{text} ({numbers})"), evidence)


def findings(runs: list[Run], accuracy_rows: list[dict], phases=PHASES) -> list[Finding]:
    """Every finding, for every RLIHF weight present (the thesis's default when none is)."""
    conditions = rlihf_conditions(runs) or [condition_name("rlihf", MAIN_W_HF)]
    result = []
    for judge in (above_sparse, close_to_dense, closer_to_path, every_subject):
        result += [judge(runs, c, phases) for c in conditions]
    result.append(weight_best(runs, phases))
    result += [decoder_vs_success(runs, c, accuracy_rows, phases) for c in conditions]
    return result


HEADINGS = {REPRODUCED: "Reproduced", NOT_REPRODUCED: "Not reproduced", UNDECIDED: "Undecided",
            TOO_FEW: f"Too few runs (fewer than {MIN_RUNS} a side, or too few subjects)", MISSING: "Not measured"}


def paragraph(found: list[Finding], trained_runs: int, steps: list[int]) -> str:
    """The verdict as one paragraph: the budget, then the findings grouped by status."""
    if steps:
        lead = f"Generated from {trained_runs} trained run{'s' if trained_runs != 1 else ''} of {', '.join(map(str, steps))} steps"
        lead += (f", below the thesis's {THESIS_STEPS} steps: nothing here speaks for or against the thesis yet."
                 if max(steps) < THESIS_STEPS else " (the thesis's budget), judged in the Late phase.")
    else:
        lead = "No trained run is evaluated yet: no finding of the thesis can be judged."
    parts = [lead] + [f"{HEADINGS[status]}: " + " ".join(f.text for f in found if f.status == status)
                      for status in STATUSES if any(f.status == status for f in found)]
    return " ".join(parts)


def verdict(runs: list[Run], accuracy_rows: list[dict], phases=PHASES) -> dict:
    """The contents of ``verdict.json``: the rules, each finding with its evidence, and the paragraph."""
    trained = [r for r in runs if not r.is_reference]
    steps = sorted({r.policy.config["steps"] for r in trained})
    found = findings(runs, accuracy_rows, phases)
    n_of = {c: sum(r.condition == c for r in trained) for c in [*BASELINES, *rlihf_conditions(runs)]}
    return {
        "phase": PHASE, "steps": steps, "below_thesis_budget": bool(steps) and max(steps) < THESIS_STEPS, "runs": n_of,
        "rules": {"min_runs": MIN_RUNS, "wide_interval": WIDE, "level": LEVEL, "resamples": RESAMPLES, "seed": SEED, "alpha": ALPHA},
        "findings": [f.to_dict() for f in found],
        "paragraph": paragraph(found, len(trained), steps),
    }
