"""Screening: is a size's miscalibration on held-out drives a per-drive bias of the prediction?

    .venv/bin/python models/scripts/fold_sizes.py RUN

Reads a finished ``python -m cumodels.realcal NAME`` run (``RUN/realcal-isotonic/explain/
detections.json``, the boxes matched at 3D IoU >= 0.5, and ``RUN/splits/foldK-test.txt``). For
h and w, per fold (its held-out drives) and over all: the boxes, the mean GT and predicted size,
the mean and std of GT - predicted, the predicted standard deviation (root of the mean
correlated-recovery variance before any map), and the correlation of predicted with GT size.
A map fitted on other drives follows the spread of the errors, not a bias that only the held-out
drive has.
"""
import numpy as np

from screen_common import matched_boxes

m, F = matched_boxes("fold_sizes.py", calibrated=True)
E = np.array([r["gt"]["param_errors"] for r in m])
V = np.array([r["calibrated"]["recovered"] for r in m])
print(f"{len(m)} matched boxes; GT - predicted, metres")
print("size | fold | boxes | GT mean | predicted mean | error mean | error std | predicted std | corr(pred, GT)")
for p, name in ((3, "h"), (4, "w")):
    pred = np.array([r["box3"][name] for r in m])
    gt = pred + E[:, p]
    for k in [*range(4), None]:
        s = F == k if k is not None else np.ones(len(m), bool)
        print(f"{name} | {'all' if k is None else k} | {s.sum()} | {gt[s].mean():.3f} | {pred[s].mean():.3f} | "
              f"{E[s, p].mean():+.3f} | {E[s, p].std():.3f} | {np.sqrt(V[s, p].mean()):.3f} | "
              f"{np.corrcoef(pred[s], gt[s])[0, 1]:.2f}")
