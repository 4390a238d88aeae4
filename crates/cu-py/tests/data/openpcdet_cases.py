"""The annotation dicts of the OpenPCDet reference cases (gen_openpcdet_reference.py and
test_openpcdet_dropin.py): numpy only, so both OpenPCDet's python and the test's read them
the same way."""

from pathlib import Path

import numpy as np


#: A Car label line (26.8 px tall: moderate and hard, not easy).
CAR_GT_LINE = "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59"


def read_anno(path, with_score: bool, lines=None) -> dict:
    """A label/result file (or its `lines`) as OpenPCDet's kitti_common.get_label_anno lays
    it out (float64; dimensions reordered from the file's h w l to l h w)."""
    if lines is None:
        lines = path.read_text().splitlines() if path.exists() else []
    rows = [line.split() for line in lines if line.strip()]
    num = lambda a, b: np.array([[float(x) for x in r[a:b]] for r in rows], dtype=np.float64).reshape(-1, b - a)
    anno = {
        "name": np.array([r[0] for r in rows]),
        "truncated": num(1, 2).reshape(-1),
        "occluded": np.array([int(r[2]) for r in rows], dtype=np.int64),
        "alpha": num(3, 4).reshape(-1),
        "bbox": num(4, 8),
        "dimensions": num(8, 11)[:, [2, 0, 1]],
        "location": num(11, 14),
        "rotation_y": num(14, 15).reshape(-1),
    }
    if with_score:
        anno["score"] = num(15, 16).reshape(-1)
    return anno


def annos_for(root, alpha=None):
    """The fixture's val frames, the GT's `dontcare` written `DontCare`, and with `alpha`
    "first" the first detection of the first frame with detections, "second" the second
    detection of every frame, given alpha -10."""
    root = Path(root)
    ids = (root / "ImageSets" / "val.txt").read_text().split()
    gt = [read_anno(root / "training" / "label_2" / f"{i}.txt", False) for i in ids]
    dt = [read_anno(root / "pred" / f"{i}.txt", True) for i in ids]
    for a in gt:
        a["name"] = np.array(["DontCare" if n.lower() == "dontcare" else n for n in a["name"]])
    if alpha == "first":
        first = next(a for a in dt if len(a["name"]))
        first["alpha"][0] = -10.0
    elif alpha == "second":
        for a in dt:
            if len(a["name"]) >= 2:
                a["alpha"][1] = -10.0
    return gt, dt
