"""Per-GT table of Car detections on a KITTI split, with recall and false positives per frame.

    python models/scripts/per_gt.py ROOT DET_DIR [--split val] [--rows]

For each GT Car: distance (ground range from the camera), occlusion, truncation, 2D box height,
the best BEV and 3D IoU with any detection and that detection's score, GT and predicted h w l.
Summary: GT cars found at BEV IoU > 0 / >= 0.7, at 3D IoU >= 0.5 / >= 0.7; false positives
(detections that overlap no GT Car in BEV; those in DontCare or Van regions count too, unlike
the devkit) per frame, and above score 0.7; the spread (std) of predicted vs GT h, w, l over
GT cars matched at 3D IoU >= 0.5. A small-set companion of `cu eval` for a change of 2-3 cars to
be visible for what it is.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from cumodels import geometry
from cumodels.data import read_labels


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("root", type=Path)
    ap.add_argument("det", type=Path)
    ap.add_argument("--split", default="val")
    ap.add_argument("--rows", action="store_true", help="print one row per GT car")
    ap.add_argument("--json", type=Path, help="also write the summary as JSON")
    a = ap.parse_args(argv)
    ids = (a.root / "ImageSets" / f"{a.split}.txt").read_text().split()
    rows, fps = [], []
    for i in ids:
        gt = [o for o in read_labels(a.root / "training/label_2" / f"{i}.txt") if o.cls == "Car"]
        p = a.det / f"{i}.txt"
        lines = p.read_text().splitlines() if p.exists() else []
        det = read_labels(p) if p.exists() else []
        score = np.array([float(ln.split()[15]) for ln in lines if ln.split()])
        G = np.array([o.box for o in gt]).reshape(-1, 7)
        D = np.array([o.box for o in det]).reshape(-1, 7)
        shape = (len(G), len(D))
        iou3 = geometry.iou3d_matrix(G, D) if all(shape) else np.zeros(shape)
        bev = geometry.iou3d_matrix(G, D, bev_only=True) if all(shape) else np.zeros(shape)
        for g, o in enumerate(gt):
            j = int(np.argmax(bev[g])) if len(D) else -1
            rows.append({
                "frame": i, "distance": float(np.hypot(o.box[0], o.box[2])), "occluded": o.occ,
                "truncated": o.trunc, "height_px": float(o.bbox[3] - o.bbox[1]),
                "bev_iou": float(bev[g].max()) if len(D) else 0.0,
                "iou3d": float(iou3[g].max()) if len(D) else 0.0,
                "score": float(score[j]) if j >= 0 else None,
                "gt_hwl": [float(v) for v in o.box[3:6]],
                "pred_hwl": [float(v) for v in D[j][3:6]] if j >= 0 else None,
            })
        for k in range(len(D)):
            if len(G) == 0 or bev[:, k].max() == 0:
                fps.append({"frame": i, "score": float(score[k]), "distance": float(np.hypot(D[k][0], D[k][2]))})
    if a.rows:
        for r in rows:
            pred = "-" if r["pred_hwl"] is None else " ".join(f"{v:.2f}" for v in r["pred_hwl"])
            print(f"{r['frame']} d={r['distance']:5.1f} occ={r['occluded']} trunc={r['truncated']:.2f} "
                  f"h2d={r['height_px']:5.1f} bev={r['bev_iou']:.2f} 3d={r['iou3d']:.2f} "
                  f"score={r['score'] if r['score'] is None else round(r['score'], 2)} "
                  f"gt_hwl={' '.join(f'{v:.2f}' for v in r['gt_hwl'])} pred_hwl={pred}")
    n = len(rows)
    matched = [r for r in rows if r["iou3d"] >= 0.5]
    spread = None
    if len(matched) >= 2:
        gt_std = np.std([r["gt_hwl"] for r in matched], 0)
        pr_std = np.std([r["pred_hwl"] for r in matched], 0)
        spread = {"gt_std_hwl": [round(float(v), 3) for v in gt_std], "pred_std_hwl": [round(float(v), 3) for v in pr_std]}
    summary = {
        "frames": len(ids), "gt_cars": n,
        "found_bev_gt0": sum(r["bev_iou"] > 0 for r in rows), "found_bev_0.7": sum(r["bev_iou"] >= 0.7 for r in rows),
        "recall_3d_0.5": sum(r["iou3d"] >= 0.5 for r in rows), "recall_3d_0.7": sum(r["iou3d"] >= 0.7 for r in rows),
        "false_positives": len(fps), "false_positives_per_frame": round(len(fps) / max(1, len(ids)), 2),
        "false_positives_score_gt_0.7": sum(f["score"] > 0.7 for f in fps), "size_spread_matched_3d_0.5": spread,
    }
    print(json.dumps(summary))
    if a.json:
        a.json.write_text(json.dumps({"summary": summary, "gt": rows, "false_positives": fps}, indent=1))


if __name__ == "__main__":
    main()
