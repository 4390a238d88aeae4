"""cu_kitti.get_official_eval_result against OpenPCDet's own, on the committed devkit fixture.

data/openpcdet_reference.json is what OpenPCDet's kitti_object_eval_python returned
(data/gen_openpcdet_reference.py regenerates it; it needs OpenPCDet's code and numba, which
are not committed). On this fixture its rotated IoU flips no match, so OpenPCDet's numbers
are the devkit's and cu_kitti must give the same result string, ret_dict and
PR_detail_dict, bit for bit.
"""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

import cu_kitti

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "data"))
from openpcdet_cases import CAR_GT_LINE, annos_for, read_anno  # noqa: E402

FIXTURE = HERE.parents[2] / "crates" / "cu-eval" / "tests" / "data" / "eval_fixture"
REFERENCE = json.loads((HERE / "data" / "openpcdet_reference.json").read_text())


def as_numpy_ids(classes):
    """OpenPCDet's class ids as numpy integers (as a config read into numpy gives them)."""
    return [np.int64(c) if isinstance(c, int) else c for c in classes]


def reference_pr(case, metric):
    """The reference PR_detail_dict array of a case: stored, or taken from the "ids" case
    (classes 0-5) by class index."""
    ref = REFERENCE[case]
    shape, flat = ref["pr"][metric]
    if flat is not None:
        return np.array(flat, dtype=np.float64).reshape(shape)
    ids_shape, ids_flat = REFERENCE["ids"]["pr"][metric]
    by_id = np.array(ids_flat, dtype=np.float64).reshape(ids_shape)
    names = ["Car", "Pedestrian", "Cyclist", "Van", "Person_sitting", "Truck"]
    index = [c if isinstance(c, int) else names.index(c) for c in ref["classes"]]
    out = by_id[index]
    assert list(out.shape) == shape
    return out


@pytest.mark.parametrize("case", sorted(REFERENCE))
def test_equals_openpcdet_bit_for_bit(case):
    ref = REFERENCE[case]
    gt, dt = annos_for(FIXTURE, ref["alpha"])
    pr = {}
    text, ret = cu_kitti.get_official_eval_result(gt, dt, as_numpy_ids(ref["classes"]), pr)
    assert text.splitlines() == ref["text"].splitlines()
    assert text == ref["text"]
    assert [k for k in ret] == [k for k, _ in ref["ret"]]
    for k, v in ref["ret"]:
        assert ret[k].hex() == v.hex(), (k, ret[k], v)
        # OpenPCDet's values are numpy float64, ours Python floats (README).
        assert type(ret[k]) is float
    assert list(pr) == list(ref["pr"])
    for metric in pr:
        want = reference_pr(case, metric)
        assert pr[metric].dtype == np.float64 and pr[metric].shape == want.shape, metric
        assert np.array_equal(pr[metric], want), (metric, np.abs(pr[metric] - want).max())


def test_the_reference_covers_what_the_issue_names():
    """60 lines for the three classes, 36 keys; the looser block; AOS kept when only a
    later detection has alpha -10, dropped when the first one has; Van, Person_sitting,
    Truck evaluated."""
    names = REFERENCE["names"]["text"].splitlines()
    assert len(names) == 60 and len(REFERENCE["names"]["ret"]) == 36
    assert names[10] == "Car AP@0.70, 0.50, 0.50:" and names[15] == "Car AP_R40@0.70, 0.50, 0.50:"
    assert "Pedestrian AP_R40@0.50, 0.25, 0.25:" in names
    assert len(REFERENCE["second_alpha_invalid"]["ret"]) == 36
    assert REFERENCE["second_alpha_invalid"]["text"] != REFERENCE["names"]["text"]
    first = REFERENCE["first_alpha_invalid"]
    assert len(first["ret"]) == 27 and "aos" not in first["text"] and "aos" not in first["pr"]
    ids = REFERENCE["ids"]["text"].splitlines()
    assert len(ids) == 120 and "Truck AP@0.50, 0.50, 0.50:" in ids and "Van AP@0.70, 0.50, 0.50:" in ids
    assert REFERENCE["ids"]["pr"]["bbox"][0] == [6, 3, 2, 41]


def test_looser_overlaps_make_a_shifted_car_a_hit():
    """A detection 0.8 m off the GT along z (3D IoU 0.63): at the official 0.7 a false
    positive in BEV / 3D, at the looser 0.5 a hit; with 41 such frames every curve is full,
    so the APs are 0 and 100 exactly."""
    det_line = CAR_GT_LINE.replace("46.70 -1.59", "47.50 -1.59") + " 0.9"
    gt = read_anno(None, False, [CAR_GT_LINE])
    dt = read_anno(None, True, [det_line])
    text, ret = cu_kitti.get_official_eval_result([gt] * 41, [dt] * 41, "Car")
    lines = text.splitlines()
    assert len(lines) == 20
    assert lines[5] == "Car AP_R40@0.70, 0.70, 0.70:"
    assert lines[6] == "bbox AP:0.0000, 100.0000, 100.0000"  # 26.8 px tall: not easy
    assert lines[7] == "bev  AP:0.0000, 0.0000, 0.0000"
    assert lines[8] == "3d   AP:0.0000, 0.0000, 0.0000"
    assert lines[15] == "Car AP_R40@0.70, 0.50, 0.50:"
    assert lines[17] == "bev  AP:0.0000, 100.0000, 100.0000"
    assert lines[18] == "3d   AP:0.0000, 100.0000, 100.0000"
    # ret_dict holds the official overlaps only, as OpenPCDet's.
    assert ret["Car_3d/moderate_R40"] == 0.0 and ret["Car_image/moderate_R40"] == 100.0
    pr = {}
    cu_kitti.get_official_eval_result([gt] * 41, [dt] * 41, [np.int64(0)], pr)
    assert pr["3d"].shape == (1, 3, 2, 41)
    assert (pr["3d"][0, 1, 0] == 0).all() and (pr["3d"][0, 1, 1] == 1).all()


def test_class_ids_and_names_that_openpcdet_rejects_raise():
    gt, dt = annos_for(FIXTURE)
    gt, dt = gt[:5], dt[:5]
    for bad, message in ((["Car", "Tram"], "unknown class 'Tram'"), ([6], "unknown class id 6"),
                         ([np.int64(-1)], "unknown class id -1"), ([np.bool_(True)], "expected class names or"),
                         ([True], "expected class names or"), ([1.0], "expected class names or"), ([], "names no class")):
        with pytest.raises(ValueError, match=f"current_classes: {message}"):
            cu_kitti.get_official_eval_result(gt, dt, bad)
    # Numpy ids and lower-case names are accepted.
    a = cu_kitti.get_official_eval_result(gt, dt, [np.int64(3), np.int32(5)])
    b = cu_kitti.get_official_eval_result(gt, dt, ["van", "Truck"])
    assert a == b and a[0].startswith("Van AP@0.70, 0.70, 0.70:\n")


def test_the_native_call_checks_its_class_rows():
    gt, dt = annos_for(FIXTURE)
    gt, dt = gt[:3], dt[:3]
    native = cu_kitti._native.evaluate_openpcdet
    for classes, message in (([("Tram", [[0.5] * 3])], "unknown class \"Tram\""),
                             ([("Car", [])], "has no minimum overlap"),
                             ([("Car", [[0.7, 1.5, 0.7]])], "minimum overlap of 1.5, outside"),
                             ([("Car", [[0.7, float("nan"), 0.7]])], "minimum overlap of NaN"),
                             ([], "names no class")):
        with pytest.raises(ValueError, match=message):
            native(gt, dt, classes)
    out = json.loads(native(gt, dt, [("person_sitting", [[0.5] * 3])]))
    assert out["classes"][0]["name"] == "Person_sitting" and len(out["classes"][0]["rows"]) == 1
