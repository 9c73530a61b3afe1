"""Binary classification metrics for error decoding (1 = error)."""

from __future__ import annotations

import numpy as np
from sklearn.metrics import roc_auc_score


def classification_metrics(p_error: np.ndarray, y: np.ndarray, threshold: float = 0.5) -> dict[str, float | int]:
    """Accuracy, balanced accuracy, ROC AUC and confusion counts of ``p_error`` against labels ``y``."""
    y = np.asarray(y).astype(int)
    predicted = (np.asarray(p_error) >= threshold).astype(int)
    tp = int(np.sum((predicted == 1) & (y == 1)))
    tn = int(np.sum((predicted == 0) & (y == 0)))
    fp = int(np.sum((predicted == 1) & (y == 0)))
    fn = int(np.sum((predicted == 0) & (y == 1)))
    recall_error = tp / (tp + fn) if tp + fn else float("nan")
    recall_correct = tn / (tn + fp) if tn + fp else float("nan")
    auc = float(roc_auc_score(y, p_error)) if 0 < y.sum() < y.size else float("nan")
    return {
        "accuracy": (tp + tn) / y.size,
        "balanced_accuracy": (recall_error + recall_correct) / 2,
        "auc": auc,
        "tn": tn,
        "fp": fp,
        "fn": fn,
        "tp": tp,
    }
