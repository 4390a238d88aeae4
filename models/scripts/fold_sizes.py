"""Screening: is a size's miscalibration on held-out drives a per-drive bias of the prediction?

    .venv/bin/python models/scripts/fold_sizes.py RUN [--bootstrap 1000] [--against RUN_A]

Reads a finished ``python -m cumodels.realcal NAME`` run (``RUN/realcal-isotonic/explain/
detections.json``, the boxes matched at 3D IoU >= 0.5, and ``RUN/splits/foldK-test.txt``). For
h and w, per fold (its held-out drives) and over all: the boxes, the mean GT and predicted size,
the mean and std of GT - predicted, the predicted standard deviation (root of the mean
correlated-recovery variance before any map), and the correlation of predicted with GT size.
A map fitted on other drives follows the spread of the errors, not a bias that only the held-out
drive has. The same for the location y (the box's bottom; camera y points down, so GT - predicted
> 0 is a bottom placed too high), the top (y - h) and the centre's height (up, so GT - predicted
< 0 is a centre too high; ``cu eval --diagnose``'s dz is its predicted - GT). Each pooled error
mean gets a 95 % percentile interval from resampling the drives (``RUN/splits/groups.tsv``) with
replacement, ``--bootstrap`` times. ``--against RUN_A`` (the same frames and drives, another
recipe) adds the paired difference of each pooled mean, RUN minus RUN_A: both runs' boxes of the
same resampled drives.
"""
import sys

import numpy as np

from screen_common import drives_of, matched_boxes_of


def option(name: str, default):
    if name in sys.argv:
        i = sys.argv.index(name)
        value = sys.argv[i + 1]
        del sys.argv[i:i + 2]
        return value
    return default


nboot = int(option("--bootstrap", 1000))
against = option("--against", None)
if len(sys.argv) != 2:
    sys.exit("usage: fold_sizes.py RUN [--bootstrap N] [--against RUN_A] (finished cumodels.realcal runs)")
QUANTITIES = ("y", "h", "w", "top y", "centre height")


def errors(run: str):
    """A run's matched boxes: their folds, drives, and per quantity (predicted, GT, predicted std)."""
    m, F = matched_boxes_of(run, calibrated=True)
    drive = drives_of(run, m)
    E = np.array([r["gt"]["param_errors"] for r in m])
    V = np.array([r["calibrated"]["recovered"] for r in m])
    box = {q: np.array([r["box3"][q] for r in m]) for q in ("y", "h", "w")}
    gt = {q: box[q] + E[:, p] for q, p in (("y", 1), ("h", 3), ("w", 4))}
    rows = {q: (box[q], gt[q], np.sqrt(V[:, p])) for q, p in (("y", 1), ("h", 3), ("w", 4))}
    # The box's top (camera y of the roof) and its centre's height above the ground (up): no
    # predicted std of their own.
    rows["top y"] = (box["y"] - box["h"], gt["y"] - gt["h"], None)
    rows["centre height"] = (-(box["y"] - box["h"] / 2), -(gt["y"] - gt["h"] / 2), None)
    return F, drive, rows


rng = np.random.default_rng(0)


def resampled_means(errs: list[np.ndarray], drives: list[np.ndarray], names: list[str]) -> np.ndarray:
    """For each of ``nboot`` drive resamples (with replacement, over ``names``), the pooled mean
    of each of ``errs`` over the boxes of the drawn drives: an array [nboot, len(errs)]."""
    members = [[np.flatnonzero(d == n) for n in names] for d in drives]
    out = np.empty((nboot, len(errs)))
    for b in range(nboot):
        draw = rng.integers(0, len(names), len(names))
        for k, e in enumerate(errs):
            idx = np.concatenate([members[k][j] for j in draw])
            out[b, k] = e[idx].mean() if len(idx) else np.nan
    return out


def interval(x: np.ndarray) -> str:
    lo, hi = np.nanpercentile(x, [2.5, 97.5])
    return f"[{lo:+.3f}, {hi:+.3f}]"


F, drive, rows = errors(sys.argv[1])
names = sorted(set(drive))
print(f"{len(F)} matched boxes of {len(names)} drives; GT - predicted, metres; [95 % drive-bootstrap "
      f"interval, {nboot} resamples]")
print("quantity | fold | boxes | GT mean | predicted mean | error mean | error std | predicted std | corr(pred, GT)")
for name in QUANTITIES:
    pred, gt, sd = rows[name]
    err = gt - pred
    for k in [*range(4), None]:
        s = F == k if k is not None else np.ones(len(F), bool)
        ci = " " + interval(resampled_means([err], [drive], names)[:, 0]) if k is None else ""
        psd = f"{np.sqrt((sd[s] ** 2).mean()):.3f}" if sd is not None else "-"
        print(f"{name} | {'all' if k is None else k} | {s.sum()} | {gt[s].mean():.3f} | {pred[s].mean():.3f} | "
              f"{err[s].mean():+.3f}{ci} | {err[s].std():.3f} | {psd} | {np.corrcoef(pred[s], gt[s])[0, 1]:.2f}")
if against:
    Fa, drive_a, rows_a = errors(against)
    both = sorted(set(drive) | set(drive_a))
    print(f"\npaired: {sys.argv[1]} (B) minus {against} (A), the same {len(both)} drives resampled in both, "
          f"{nboot} resamples")
    print("quantity | A error mean | B error mean | B - A [95 % interval] | |B| < |A| in")
    for name in QUANTITIES:
        eb = rows[name][1] - rows[name][0]
        ea = rows_a[name][1] - rows_a[name][0]
        r = resampled_means([ea, eb], [drive_a, drive], both)
        d = r[:, 1] - r[:, 0]
        closer = np.nanmean(np.abs(r[:, 1]) < np.abs(r[:, 0]))
        print(f"{name} | {ea.mean():+.3f} | {eb.mean():+.3f} | {eb.mean() - ea.mean():+.3f} {interval(d)} | "
              f"{100 * closer:.1f} %")
