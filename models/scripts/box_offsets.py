"""Screening: would a vertical offset fitted on other drives correct the boxes of held-out ones?

    .venv/bin/python models/scripts/box_offsets.py RUN OUT [--fields yh]
    cu eval --data ../shared/kitti-real-train --split RUN/splits/all.txt --pred RUN/oof \
        --compare OUT --classes Car --bootstrap 1000 --groups RUN/splits/groups.tsv

RUN is a finished cross-validation run (``python -m cumodels.experiment run NAME``: its
``oof/`` result files and ``splits/foldK-test.txt``). A detection (score > 0.3) is paired with
the GT car whose centre is nearest in the ground plane, within 1 m. For each fold the mean
GT - predicted offset of the chosen fields (y: the bottom centre's camera y; h, w, l: sizes) is
taken over the other folds' pairs and added to the fold's own detections, which are written to
OUT as KITTI result files. Prints the pairs' mean offsets overall and per fold.
"""
import argparse
import os

import numpy as np

from screen_common import folds_of

ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
ap.add_argument("run")
ap.add_argument("out")
ap.add_argument("--fields", default="yh", help="any of y h w l (default yh)")
ap.add_argument("--labels", default="../shared/kitti-real-train/training/label_2")
a = ap.parse_args()
col = {"y": 12, "h": 8, "w": 9, "l": 10}
fields = [f for f in "yhwl" if f in a.fields]
fold = folds_of(a.run)


def cars(path):
    if not os.path.exists(path):
        return []
    return [f for f in (line.split() for line in open(path)) if f and f[0] == "Car"]


pairs = []
for i, k in fold.items():
    gts = cars(f"{a.labels}/{i}.txt")
    for d in cars(f"{a.run}/oof/{i}.txt"):
        if float(d[15]) <= 0.3 or not gts:
            continue
        r, g = min((np.hypot(float(g[11]) - float(d[11]), float(g[13]) - float(d[13])), g) for g in gts)
        if r < 1.0:
            pairs.append([k] + [float(g[col[f]]) - float(d[col[f]]) for f in fields])
P = np.array(pairs)
print(f"{len(P)} pairs; mean GT - predicted {dict(zip(fields, P[:, 1:].mean(0).round(3).tolist()))}")
for k in range(4):
    print(f"  fold {k} ({int((P[:, 0] == k).sum())} pairs): {P[P[:, 0] == k, 1:].mean(0).round(3).tolist()}")
os.makedirs(a.out, exist_ok=True)
for i, k in fold.items():
    off = P[P[:, 0] != k, 1:].mean(0)
    lines = []
    src = f"{a.run}/oof/{i}.txt"
    for line in open(src) if os.path.exists(src) else []:
        f = line.split()
        if f and f[0] == "Car":
            for n, o in zip(fields, off):
                f[col[n]] = f"{float(f[col[n]]) + o:.4f}"
            line = " ".join(f) + "\n"
        lines.append(line)
    with open(f"{a.out}/{i}.txt", "w") as fh:
        fh.writelines(lines)
