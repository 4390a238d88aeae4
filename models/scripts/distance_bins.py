"""Screening: would calibration maps conditioned on distance help on held-out drives?

    .venv/bin/python models/scripts/distance_bins.py ~/.cache/cu/runs/realft-both

Reads a finished ``python -m cumodels.realcal NAME`` run (``RUN/realcal-isotonic/explain/
detections.json``: the matched boxes' parameter errors, distances and correlated-recovery
variances) and the run's folds (``RUN/splits/foldK-test.txt``). For each fold it fits a variance
factor per box parameter on the other folds' matched boxes, once globally and once per distance
bin (0-20, 20-40, 40+ m; each bin's factor shrunk toward the global one with 20 pseudo-boxes),
and scores the fold's own boxes: ECE over 19 central-interval levels (Gaussian), mean z^2
overall and per bin. Variance scaling only (not the isotonic maps `cu calibrate` fits): it
asks whether the error's growth with range differs from the predicted variance's.
"""
import numpy as np

from screen_common import central_ece, matched_boxes, normal_cdf

m, F = matched_boxes("distance_bins.py", calibrated=True)
E = np.array([r["gt"]["param_errors"] for r in m])
V = np.array([r["calibrated"]["recovered"] for r in m])
D = np.array([r["distance"] for r in m])
P = ["x", "y", "z", "h", "w", "l", "ry"]
edges = [0, 20, 40, 1e9]
B = np.digitize(D, edges[1:-1])
def ece(z):
    return central_ece(normal_cdf(z))
def fit_factor(e2v, prior=None, n0=20):
    # mean of e^2/v, shrunk toward prior with n0 pseudo-samples
    if prior is None: return float(np.mean(e2v))
    return float((np.sum(e2v) + n0 * prior) / (len(e2v) + n0))
out = {}
for name in ("global", "by-distance"):
    Z = np.zeros_like(E)
    for k in range(4):
        tr, te = F != k, F == k
        for p in range(7):
            r = E[tr, p] ** 2 / V[tr, p]
            g = fit_factor(r)
            if name == "global":
                f = np.full(te.sum(), g)
            else:
                fb = [fit_factor(r[B[tr] == b], g) if np.any(B[tr] == b) else g for b in range(3)]
                f = np.array([fb[b] for b in B[te]])
            Z[te, p] = E[te, p] / np.sqrt(f * V[te, p])
    out[name] = Z
print(f"{len(m)} matched boxes; bins {edges[:-1]} m: n = {[int((B==b).sum()) for b in range(3)]}")
print("variance scaling fitted on the other folds (cross-fitted by fold), scored on each fold's own drives")
print("param | method | ECE | mean z^2 overall | mean z^2 per bin 0-20 / 20-40 / 40+")
for p in range(7):
    for name, Z in out.items():
        z = Z[:, p]
        per = " / ".join(f"{np.mean(z[B==b]**2):.2f}" for b in range(3))
        print(f"{P[p]} | {name} | {ece(z):.3f} | {np.mean(z**2):.2f} | {per}")
