"""Screening: should the real-frame maps weigh each drive equally rather than each box?

    .venv/bin/python models/scripts/drive_weights.py RUN

One drive can hold most of a run's matched boxes (drive_0001: 114 of the default recipe's 201),
so a fit over boxes is mostly that drive's. Reads a finished ``python -m cumodels.realcal NAME``
run (``RUN/realcal-isotonic/explain/detections.json``, ``RUN/splits/foldK-test.txt`` and
``RUN/splits/groups.tsv``). For each fold, a variance factor per box parameter (and, with
"+shift", a mean error) is fitted on the other folds' matched boxes, each box weighing 1 ("box")
or 1 / its drive's box count ("drive"), and the fold's own boxes are scored. Printed per
parameter and fit: the ECE over 19 central-interval levels (Gaussian) with every box weighing 1,
the same with every drive weighing 1, and mean z^2. Variance scaling only, like
``distance_bins.py``.
"""
import sys

import numpy as np

from screen_common import LEVELS, central_ece, drives_of, matched_boxes, normal_cdf

m, F = matched_boxes("drive_weights.py", calibrated=True)
G = drives_of(sys.argv[1], m)
E = np.array([r["gt"]["param_errors"] for r in m])
V = np.array([r["calibrated"]["recovered"] for r in m])
count = {d: int((G == d).sum()) for d in set(G)}
per_drive = np.array([1.0 / count[g] for g in G])


def drive_ece(z) -> float:
    """``central_ece`` with each drive's boxes sharing one unit of weight."""
    u = np.abs(normal_cdf(z) - 0.5) * 2
    return float(np.mean([abs(np.sum(per_drive * (u <= p)) / np.sum(per_drive) - p) for p in LEVELS]))


print(f"{len(m)} matched boxes of {len(count)} drives, boxes per drive {sorted(count.values(), reverse=True)}")
print("param | fit | ECE (boxes weigh 1) | ECE (drives weigh 1) | mean z^2")
for p, name in enumerate(["x", "y", "z", "h", "w", "l", "ry"]):
    for fit in ("box", "drive", "box+shift", "drive+shift"):
        z = np.zeros(len(m))
        for k in range(4):
            tr, te = F != k, F == k
            w = per_drive[tr] if fit.startswith("drive") else np.ones(int(tr.sum()))
            mu = float(np.sum(w * E[tr, p]) / np.sum(w)) if fit.endswith("shift") else 0.0
            f = float(np.sum(w * (E[tr, p] - mu) ** 2 / V[tr, p]) / np.sum(w))
            z[te] = (E[te, p] - mu) / np.sqrt(f * V[te, p])
        print(f"{name} | {fit} | {central_ece(normal_cdf(z)):.3f} | {drive_ece(z):.3f} | {np.mean(z ** 2):.2f}")
