"""cu's exact KITTI object evaluator (the C++ devkit's semantics, float64 rotated IoU), and
cu's LiDAR 3D detector.

Three evaluation entry points:

- :func:`evaluate` — label and result files, the report of ``cu eval --json`` as a dict;
- :func:`evaluate_annos` — OpenPCDet's per-frame annotation dicts, the same report;
- :func:`get_official_eval_result` — the signature and return shape of
  ``kitti_object_eval_python.eval.get_official_eval_result``, so an OpenPCDet user switches
  with one import line::

      import cu_kitti as kitti_eval   # instead of: from .kitti_object_eval_python import eval as kitti_eval

Malformed input raises ``ValueError`` naming the frame and field (``OSError`` for missing
or unreadable files).

Detection: :class:`Detector` (``cu detect``'s code path, ONNX Runtime from the ``onnxruntime``
wheel), and over many machines ``python -m cu_kitti.ray_detect`` (Ray Data, the extra
``cu-kitti[ray]``).
"""

from __future__ import annotations

import json
import operator
import os
from pathlib import Path

import numpy as np

from . import _native
from .detector import Detector, detections_arrays

__all__ = ["evaluate", "evaluate_annos", "get_official_eval_result", "CLASSES", "Detector", "detections_arrays"]

#: The classes the KITTI benchmark evaluates, in the devkit's order.
CLASSES = ("Car", "Pedestrian", "Cyclist")

# OpenPCDet's integer class ids (eval.py's class_to_name). evaluate / evaluate_annos report
# the benchmark's three; get_official_eval_result takes all six.
_CLASS_IDS = {0: "Car", 1: "Pedestrian", 2: "Cyclist", 3: "Van", 4: "Person_sitting", 5: "Truck"}

# get_official_eval_result's two rows of minimum overlaps per class, each (bbox, bev, 3d):
# the official one, then the looser one OpenPCDet prints too (its min_overlaps[0] / [1]).
_OPENPCDET_OVERLAPS = {
    "Car": ((0.7, 0.7, 0.7), (0.7, 0.5, 0.5)),
    "Pedestrian": ((0.5, 0.5, 0.5), (0.5, 0.25, 0.25)),
    "Cyclist": ((0.5, 0.5, 0.5), (0.5, 0.25, 0.25)),
    "Van": ((0.7, 0.7, 0.7), (0.7, 0.5, 0.5)),
    "Person_sitting": ((0.5, 0.5, 0.5), (0.5, 0.25, 0.25)),
    "Truck": ((0.7, 0.7, 0.7), (0.5, 0.5, 0.5)),
}


def _class_names(classes, what="classes", known=CLASSES):
    """Canonical class names of ``classes``: a name, an OpenPCDet class id (a Python or
    numpy integer) or a sequence of them; names compare case-insensitively."""
    if isinstance(classes, str) or not hasattr(classes, "__iter__"):
        classes = [classes]
    canonical = {k.lower(): k for k in known}
    out = []
    for c in classes:
        if isinstance(c, str):
            name = c.strip()
        elif isinstance(c, (bool, np.bool_)):
            name = None
        else:
            try:
                idx = operator.index(c)
            except TypeError:
                raise ValueError(f"{what}: expected class names or OpenPCDet class ids, got {c!r}") from None
            name = _CLASS_IDS.get(idx)
            if name is None:
                raise ValueError(f"{what}: unknown class id {idx} (OpenPCDet's are 0-5)")
        if name is None:
            raise ValueError(f"{what}: expected class names or OpenPCDet class ids, got {c!r}")
        if name.lower() not in canonical:
            if known == CLASSES:
                hint = ("evaluate and evaluate_annos report Car, Pedestrian, Cyclist; "
                        "get_official_eval_result also takes Van, Person_sitting, Truck")
            else:
                hint = f"OpenPCDet's classes are {', '.join(known)}"
            raise ValueError(f"{what}: unknown class {c!r} ({hint})")
        out.append(canonical[name.lower()])
    if not out:
        raise ValueError(f"{what}: names no class")
    return out


def evaluate(gt_dir, pred_dir, split=None, classes=CLASSES) -> dict:
    """KITTI AP of the result files in ``pred_dir`` against the labels of ``gt_dir``.

    ``gt_dir`` is a KITTI object root (with ``training/label_2``) or a directory of label
    files (``<id>.txt``, 15 fields). ``pred_dir`` holds ``<id>.txt`` result files (16 fields,
    the last the score); a missing file means no detections. ``split`` selects the frames:
    ``None`` for every label file, a split name (``ROOT/ImageSets/<split>.txt``), a path to
    an id list, or a sequence of ids. Returns ``cu eval --json``'s report:
    ``{"ap": {class: {"bbox"|"bev"|"3d"|"aos": {"R11": [e, m, h], "R40": [e, m, h]}}},
    "frames": N, "gt": {class: [e, m, h]}, "detections": {class: n}}`` (AP in percent).
    """
    gt_dir = Path(os.fspath(gt_dir))
    root = gt_dir if (gt_dir / "training" / "label_2").is_dir() else None
    label_dir = root / "training" / "label_2" if root is not None else gt_dir
    ids = split_file = None
    if split is None:
        pass
    elif isinstance(split, (str, os.PathLike)):
        named = root / "ImageSets" / f"{os.fspath(split)}.txt" if root is not None else None
        if Path(os.fspath(split)).is_file():
            split_file = os.fspath(split)
        elif named is not None and named.is_file():
            split_file = os.fspath(named)
        else:
            raise ValueError(
                f"split {os.fspath(split)!r}: neither an id-list file nor "
                + (str(named) if named is not None else "a split name (gt_dir is not a KITTI root)")
            )
    else:
        try:
            ids = [str(i) for i in split]
        except TypeError:
            raise ValueError(f"split: expected None, a name, a path or a sequence of ids, got {split!r}") from None
        if not ids:
            raise ValueError("split: names no frame")
    out = _native.evaluate_dirs(
        os.fspath(label_dir), os.fspath(pred_dir), ids, split_file, _class_names(classes)
    )
    return json.loads(out)


def evaluate_annos(gt_annos, dt_annos, classes=CLASSES) -> dict:
    """KITTI AP of OpenPCDet-style annotation dicts; the same report as :func:`evaluate`.

    ``gt_annos[i]`` / ``dt_annos[i]`` are frame ``i``'s dicts with numpy arrays (or lists):
    ``name`` (n,), ``truncated`` (n,), ``occluded`` (n,), ``alpha`` (n,), ``bbox`` (n, 4)
    ``x1 y1 x2 y2``, ``dimensions`` (n, 3) in OpenPCDet's ``l h w`` order, ``location``
    (n, 3) camera ``x y z`` of the bottom centre, ``rotation_y`` (n,), and for detections
    ``score`` (n,). Extra keys are ignored. float64 arrays give exactly the numbers of the
    same label files; float32 ones are widened as stored.
    """
    return json.loads(_native.evaluate_annos(gt_annos, dt_annos, _class_names(classes)))


def _triple(label, v, digits):
    return f"{label} AP:{v[0]:.{digits}f}, {v[1]:.{digits}f}, {v[2]:.{digits}f}"


def get_official_eval_result(gt_annos, dt_annos, current_classes, PR_detail_dict=None):
    """Drop-in for OpenPCDet's ``kitti_object_eval_python.eval.get_official_eval_result``.

    Returns ``(result_str, ret_dict)`` as OpenPCDet does. ``result_str``: per class, for the
    official minimum overlaps and then the looser ones (Car 0.7 / 0.5 / 0.5 for bbox / bev /
    3d, Pedestrian and Cyclist 0.5 / 0.25 / 0.25), an R11 block ``"<Class> AP@a, b, c:"`` and
    an R40 block ``"<Class> AP_R40@a, b, c:"``, each with the lines ``bbox``, ``bev``, ``3d``
    and, when AOS is computed, ``aos`` (20 lines a class with AOS). ``ret_dict``: the R40 AP
    at the official overlaps, ``'<Class>_aos/{easy,moderate,hard}_R40'`` (when AOS is
    computed), then ``_3d``, ``_bev``, ``_image`` (AP in percent, Python floats).

    ``current_classes`` is a name, an OpenPCDet class id (0 Car, 1 Pedestrian, 2 Cyclist,
    3 Van, 4 Person_sitting, 5 Truck; Python or numpy integers) or a list of them; Van,
    Person_sitting and Truck are evaluated by the devkit's rules (no neighbour class) at
    OpenPCDet's overlaps. AOS is computed, as OpenPCDet decides it, when the first frame
    with detections has a first detection whose alpha is not -10. ``PR_detail_dict``, when a
    dict, receives OpenPCDet's precision arrays: ``'bbox'``, ``'aos'`` (when computed),
    ``'bev'``, ``'3d'``, each float64 of shape ``(len(current_classes), 3, 2, 41)`` (class,
    difficulty, overlap row, the 41-point curve R11 and R40 are read from).

    The numbers are the devkit's (float64 IoU). OpenPCDet's equal them except where its
    float32 rotated IoU flips a match, and in the few other places crates/cu-py/README.md
    lists (degenerate box pairs, a ``DontCare`` spelt otherwise).
    """
    names = _class_names(current_classes, "current_classes", tuple(_OPENPCDET_OVERLAPS))
    unique = list(dict.fromkeys(names))
    out = json.loads(_native.evaluate_openpcdet(
        gt_annos, dt_annos, [(n, [list(r) for r in _OPENPCDET_OVERLAPS[n]]) for n in unique]))
    by_name = {c["name"]: c for c in out["classes"]}
    aos = out["aos"]
    metrics = ("bbox", "bev", "3d") + (("aos",) if aos else ())
    lines = []
    ret = {}
    for name in names:
        rows = by_name[name]["rows"]
        for row in rows:
            ov = ", ".join(f"{v:.2f}" for v in row["min_overlap"])
            ap = row["ap"]
            for method, suffix in (("R11", ""), ("R40", "_R40")):
                lines.append(f"{name} AP{suffix}@{ov}:")
                for metric, label in (("bbox", "bbox"), ("bev", "bev "), ("3d", "3d  ")):
                    lines.append(_triple(label, ap[metric][method], 4))
                if aos:
                    lines.append(_triple("aos ", ap["aos"][method], 2))
        # OpenPCDet's key order: aos (when computed), then 3d, bev, image; official overlaps.
        official = rows[0]["ap"]
        for metric, key in ((("aos", "aos"),) if aos else ()) + (("3d", "3d"), ("bev", "bev"), ("bbox", "image")):
            for d, diff in enumerate(("easy", "moderate", "hard")):
                ret[f"{name}_{key}/{diff}_R40"] = official[metric]["R40"][d]
    if PR_detail_dict is not None:
        for metric in ("bbox", "aos", "bev", "3d"):
            if metric in metrics:
                PR_detail_dict[metric] = np.array(
                    [[[row["precision"][metric][d] for row in by_name[n]["rows"]] for d in range(3)]
                     for n in names], dtype=np.float64)
    return "".join(line + "\n" for line in lines), ret
