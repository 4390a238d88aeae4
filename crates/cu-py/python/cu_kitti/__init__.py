"""cu's exact KITTI object evaluator (the C++ devkit's semantics, float64 rotated IoU).

Three entry points:

- :func:`evaluate` — label and result files, the report of ``cu eval --json`` as a dict;
- :func:`evaluate_annos` — OpenPCDet's per-frame annotation dicts, the same report;
- :func:`get_official_eval_result` — the signature and return shape of
  ``kitti_object_eval_python.eval.get_official_eval_result``, so an OpenPCDet user switches
  with one import line::

      import cu_kitti as kitti_eval   # instead of: from .kitti_object_eval_python import eval as kitti_eval

Malformed input raises ``ValueError`` naming the frame and field (``OSError`` for missing
or unreadable files).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from . import _native

__all__ = ["evaluate", "evaluate_annos", "get_official_eval_result", "CLASSES"]

#: The classes the KITTI benchmark evaluates, in the devkit's order.
CLASSES = ("Car", "Pedestrian", "Cyclist")

# OpenPCDet's integer class ids (eval.py's class_to_name); cu evaluates the first three.
_CLASS_IDS = {0: "Car", 1: "Pedestrian", 2: "Cyclist", 3: "Van", 4: "Person_sitting", 5: "Truck"}
_MIN_OVERLAP = {"Car": 0.7, "Pedestrian": 0.5, "Cyclist": 0.5}


def _class_names(classes, what="classes"):
    if isinstance(classes, (str, int)):
        classes = [classes]
    out = []
    for c in classes:
        if isinstance(c, bool) or not isinstance(c, (str, int)):
            raise ValueError(f"{what}: expected class names or OpenPCDet class ids, got {c!r}")
        name = _CLASS_IDS.get(c) if isinstance(c, int) else c
        if name is None or name.strip().lower() not in {k.lower() for k in CLASSES}:
            raise ValueError(f"{what}: unknown class {c!r} (cu_kitti evaluates Car, Pedestrian, Cyclist)")
        out.append(name.strip())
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


def _line(text, lines):
    lines.append(text)


def get_official_eval_result(gt_annos, dt_annos, current_classes, PR_detail_dict=None):
    """Drop-in for OpenPCDet's ``kitti_object_eval_python.eval.get_official_eval_result``.

    Returns ``(result_str, ret_dict)``: the text block OpenPCDet logs (the official
    minimum overlaps, R11 then R40, per class) and the dict its tensorboard logging reads,
    ``'<Class>_{3d,bev,image}/{easy,moderate,hard}_R40'`` and, when detections carry a valid
    alpha, ``'<Class>_aos/{easy,moderate,hard}_R40'`` (AP in percent). ``current_classes`` is a
    name, an OpenPCDet class id (0 Car, 1 Pedestrian, 2 Cyclist) or a list of them.

    Differences from the numba original: the numbers are the devkit's (float64 IoU); only the
    official-overlap block is printed (not the second, looser "AP@0.70, 0.50, 0.50" block of
    BEV/3D at 0.5/0.25); ``PR_detail_dict`` is accepted and left unchanged.
    """
    names = _class_names(current_classes, "current_classes")
    report = evaluate_annos(gt_annos, dt_annos, names)
    lines = []
    ret = {}
    for name in names:
        cls = next(k for k in report["ap"] if k.lower() == name.lower())
        ap = report["ap"][cls]
        ov = _MIN_OVERLAP[cls]
        aos = "aos" in ap
        for method, suffix in (("R11", ""), ("R40", "_R40")):
            _line(f"{cls} AP{suffix}@{ov:.2f}, {ov:.2f}, {ov:.2f}:", lines)
            for metric, label in (("bbox", "bbox"), ("bev", "bev "), ("3d", "3d  ")):
                v = ap[metric][method]
                _line(f"{label} AP:{v[0]:.4f}, {v[1]:.4f}, {v[2]:.4f}", lines)
            if aos:
                v = ap["aos"][method]
                _line(f"aos  AP:{v[0]:.2f}, {v[1]:.2f}, {v[2]:.2f}", lines)
        # OpenPCDet's key order: aos (when computed), then 3d, bev, image.
        for metric, key in ((("aos", "aos"),) if aos else ()) + (("3d", "3d"), ("bev", "bev"), ("bbox", "image")):
            for d, diff in enumerate(("easy", "moderate", "hard")):
                ret[f"{cls}_{key}/{diff}_R40"] = ap[metric]["R40"][d]
    return "".join(line + "\n" for line in lines), ret
