"""Screening: would one corner-axis map per corner row (0-3, 4-7) help on held-out drives?

    .venv/bin/python models/scripts/corner_rows.py ~/.cache/cu/runs/default-recipe-cv

Reads a finished ``python -m cumodels.realcal NAME`` run (``RUN/realcal-isotonic/explain/
detections.json``: each matched box's 8 x 3 corner errors and raw Laplace scales) and the run's
folds (``RUN/splits/foldK-test.txt``). Per corner axis, each corner's error is mapped through its
Laplace CDF (the PIT value); for each fold an isotonic map (the empirical CDF of those values) is
fitted on the other folds' boxes, once for all 8 corners and once per row of 4, and the fold's own
values go through it. Printed: the ECE over 19 central-interval levels of the raw values and of
each cross-fitted map, and the mean corner error per corner.
"""
import numpy as np

from screen_common import central_ece as ece
from screen_common import matched_boxes

m, F = matched_boxes("corner_rows.py")
E = np.array([r["gt"]["corner_errors"] for r in m])  # boxes x 8 corners x 3 axes
S = np.array([r["scales"] for r in m])
U = np.where(E < 0, 0.5 * np.exp(E / S), 1 - 0.5 * np.exp(-E / S))
def fit_apply(train, test):
    s = np.sort(train.ravel())
    return np.searchsorted(s, test, side="right") / len(s)


print(f"{len(m)} matched boxes; mean corner error per corner (GT - predicted):")
for a, name in enumerate("xyz"):
    print(f"  {name}: {E[:, :, a].mean(0).round(3).tolist()}")
print("axis | raw ECE | one map, cross-fitted by fold | one map per row (rows 0-3 / 4-7)")
for a, name in enumerate("xyz"):
    one, rows = np.zeros(U.shape[:2]), np.zeros(U.shape[:2])
    for k in range(4):
        tr, te = F != k, F == k
        one[te] = fit_apply(U[tr, :, a], U[te, :, a])
        for r in (slice(0, 4), slice(4, 8)):
            rows[te, r] = fit_apply(U[tr, r, a], U[te, r, a])
    print(f"corner {name} | {ece(U[:, :, a]):.3f} | {ece(one):.3f} | {ece(rows):.3f} "
          f"({ece(rows[:, :4]):.3f} / {ece(rows[:, 4:]):.3f})")
