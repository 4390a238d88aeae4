"""What the screens (``distance_bins.py``, ``corner_rows.py``, ``box_offsets.py``) share: a
cross-validation run's folds, a finished ``python -m cumodels.realcal NAME`` run's matched boxes
with their folds, the standard normal CDF, and the ECE over 19 central-interval levels of PIT
values."""
import json
import sys
from math import erf, sqrt

import numpy as np

LEVELS = np.linspace(0.05, 0.95, 19)


def folds_of(run: str) -> dict:
    """Frame id -> fold of a cross-validation run (``RUN/splits/foldK-test.txt``, 4 folds)."""
    fold = {}
    for k in range(4):
        for i in open(f"{run}/splits/fold{k}-test.txt").read().split():
            fold[i] = k
    return fold


def drives_of(run: str, boxes) -> np.ndarray:
    """The drive of each of ``boxes`` (their ``frame``), from ``RUN/splits/groups.tsv``."""
    groups = dict(line.split("\t")[:2] for line in open(f"{run}/splits/groups.tsv").read().splitlines()
                  if "\t" in line)
    return np.array([groups[r["frame"]] for r in boxes])


def matched_boxes(script: str, calibrated: bool = False):
    """The run named by ``sys.argv[1]``: its matched boxes (``RUN/realcal-isotonic/explain/
    detections.json``; with ``calibrated``, only those with calibrated values) and each box's
    fold (``RUN/splits/foldK-test.txt``) as an array."""
    if len(sys.argv) != 2:
        sys.exit(f"usage: {script} RUN (a finished cumodels.realcal run directory)")
    return matched_boxes_of(sys.argv[1], calibrated)


def matched_boxes_of(run: str, calibrated: bool = False):
    """``matched_boxes`` of the run directory ``run``."""
    d = json.load(open(f"{run}/realcal-isotonic/explain/detections.json"))
    fold = folds_of(run)
    m = [r for r in d if r["matched_gt"] is not None and (r["calibrated"] or not calibrated)]
    return m, np.array([fold[r["frame"]] for r in m])


def normal_cdf(z):
    """The standard normal CDF of ``z`` (an array), elementwise: a z-score's PIT value."""
    return 0.5 * (1 + np.vectorize(erf)(np.asarray(z, dtype=float) / sqrt(2)))


def central_ece(u) -> float:
    """Mean over ``LEVELS`` of |share of PIT values ``u`` inside the central interval - level|."""
    return float(np.mean([abs(np.mean(np.abs(u - 0.5) * 2 <= p) - p) for p in LEVELS]))
