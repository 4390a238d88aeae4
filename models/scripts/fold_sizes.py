"""Screening: is a size's miscalibration on held-out drives a per-drive bias of the prediction?

    .venv/bin/python models/scripts/fold_sizes.py RUN [--bootstrap 1000]

Reads a finished ``python -m cumodels.realcal NAME`` run (``RUN/realcal-isotonic/explain/
detections.json``, the boxes matched at 3D IoU >= 0.5, and ``RUN/splits/foldK-test.txt``). For
h and w, per fold (its held-out drives) and over all: the boxes, the mean GT and predicted size,
the mean and std of GT - predicted, the predicted standard deviation (root of the mean
correlated-recovery variance before any map), and the correlation of predicted with GT size.
A map fitted on other drives follows the spread of the errors, not a bias that only the held-out
drive has. The same for the location y (the box's bottom; camera y points down, so GT - predicted
> 0 is a bottom placed too high), the top (y - h) and the centre's height (up, so GT - predicted
< 0 is a centre too high; ``cu eval --diagnose``'s dz is its predicted - GT). Each pooled error mean gets a 95 % percentile interval from
resampling the drives (``RUN/splits/groups.tsv``) with replacement, ``--bootstrap`` times.
"""
import sys

import numpy as np

from screen_common import matched_boxes

nboot = 1000
if "--bootstrap" in sys.argv:
    i = sys.argv.index("--bootstrap")
    nboot = int(sys.argv[i + 1])
    del sys.argv[i:i + 2]
m, F = matched_boxes("fold_sizes.py", calibrated=True)
groups = dict(line.split("\t")[:2] for line in open(f"{sys.argv[1]}/splits/groups.tsv").read().splitlines()
              if "\t" in line)
drive = np.array([groups[r["frame"]] for r in m])
drives = sorted(set(drive))
members = [np.flatnonzero(drive == d) for d in drives]
rng = np.random.default_rng(0)


def drive_interval(e):
    """95 % percentile interval of the mean of ``e`` over drive-bootstrap resamples."""
    means = [e[np.concatenate([members[j] for j in rng.integers(0, len(drives), len(drives))])].mean()
             for _ in range(nboot)]
    lo, hi = np.percentile(means, [2.5, 97.5])
    return f"[{lo:+.3f}, {hi:+.3f}]"


E = np.array([r["gt"]["param_errors"] for r in m])
V = np.array([r["calibrated"]["recovered"] for r in m])
print(f"{len(m)} matched boxes of {len(drives)} drives; GT - predicted, metres; [95 % drive-bootstrap "
      f"interval, {nboot} resamples]")
print("quantity | fold | boxes | GT mean | predicted mean | error mean | error std | predicted std | corr(pred, GT)")
box = {q: np.array([r["box3"][q] for r in m]) for q in ("y", "h", "w")}
gtb = {q: box[q] + E[:, p] for q, p in (("y", 1), ("h", 3), ("w", 4))}
rows = [(q, box[q], gtb[q], np.sqrt(V[:, p])) for q, p in (("y", 1), ("h", 3), ("w", 4))]
# The box's top (camera y of the roof) and its centre's height above the ground (up: what
# ``cu eval --diagnose`` reports as dz, there as predicted - GT): no predicted std of their own.
rows += [("top y", box["y"] - box["h"], gtb["y"] - gtb["h"], None),
         ("centre height", -(box["y"] - box["h"] / 2), -(gtb["y"] - gtb["h"] / 2), None)]
for name, pred, gt, sd in rows:
    err = gt - pred
    for k in [*range(4), None]:
        s = F == k if k is not None else np.ones(len(m), bool)
        ci = " " + drive_interval(err) if k is None else ""
        psd = f"{np.sqrt((sd[s] ** 2).mean()):.3f}" if sd is not None else "-"
        print(f"{name} | {'all' if k is None else k} | {s.sum()} | {gt[s].mean():.3f} | {pred[s].mean():.3f} | "
              f"{err[s].mean():+.3f}{ci} | {err[s].std():.3f} | {psd} | {np.corrcoef(pred[s], gt[s])[0, 1]:.2f}")
