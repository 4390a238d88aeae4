"""cu_kitti.Detector against `cu detect`: the same sidecar values on 20 synthetic frames and on the
15 real ones (where ../shared/kitti-sample is there), the same files from `write`, and bad input
raising ValueError that names what is wrong."""

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import cu_kitti
from conftest import needs_sample
from cu_kitti.detector import BOX_FIELDS, onnxruntime_library


@pytest.fixture(scope="module")
def det():
    return cu_kitti.Detector()


def read_points(path: Path) -> np.ndarray:
    return np.fromfile(path, dtype="<f4").reshape(-1, 4)


def rows(values, shape):
    """float64 rows of sidecar values, NaN for null (how Detector reports a missing recovery)."""
    out = np.full((len(values),) + shape, np.nan)
    for i, v in enumerate(values):
        if v is not None:
            out[i] = v
    return out


def assert_arrays_equal_sidecar(got: dict, side: dict):
    """Every array of `got` against the sidecar's own values, field by field, to the bit."""
    dets = side["detections"]
    n = len(dets)
    assert list(got["class"]) == [d["class"] for d in dets]
    assert got["score"].dtype == np.float32
    assert got["score"].tolist() == [float(np.float32(d["score"])) for d in dets]
    assert got["box"].shape == (n, 7)
    assert got["box"].tolist() == [[d["box"][k] for k in BOX_FIELDS] for d in dets]
    assert got["alpha"].tolist() == [d["alpha"] for d in dets]
    np.testing.assert_array_equal(got["bbox"], rows([d["bbox"] for d in dets], (4,)))
    assert got["corners"].tolist() == [d["corners"] for d in dets]
    assert side["log_scales"] == "corners24"
    assert got["log_scales"].dtype == np.float32
    assert got["log_scales"].tolist() == [[float(np.float32(v)) for v in d["log_scales"]] for d in dets]
    assert got["scales"].tolist() == [d["scales"] for d in dets]
    assert got["corner_variances"].tolist() == [d["corner_variances"] for d in dets]
    pv = [d.get("pairs_variances") for d in dets]
    np.testing.assert_array_equal(
        got["pairs_variances"], rows([None if p is None else [p[k] for k in BOX_FIELDS] for p in pv], (7,)))
    np.testing.assert_array_equal(got["pairs_y_center"], rows([None if p is None else p["y_center"] for p in pv], ()))
    np.testing.assert_array_equal(got["wls_covariance"], rows([d.get("wls_covariance") for d in dets], (7, 7)))
    cal = [d.get("calibrated") for d in dets]
    assert side["calibration"]["applied"], "the embedded bundle is calibrated"
    c = got["calibrated"]
    assert list(c["method"]) == [x["method"] if x else "" for x in cal]
    for key, shape in (("recovered_variances", (7,)), ("variances", (7,))):
        np.testing.assert_array_equal(c[key], rows([[x[key][k] for k in BOX_FIELDS] if x else None for x in cal], shape))
    np.testing.assert_array_equal(c["covariance"], rows([x["covariance"] if x else None for x in cal], (7, 7)))
    np.testing.assert_array_equal(c["scales"], rows([x["scales"] if x else None for x in cal], (8, 3)))


def check_frames(det, frames, min_boxes):
    boxes = 0
    for i in frames.ids:
        side = json.loads((frames.out / f"{i}.json").read_text())
        got = det.detect(read_points(frames.velodyne(i)), calib=frames.calib(i), image_size=side["image_size"])
        assert got["sidecar"]["detections"] == side["detections"], i
        assert_arrays_equal_sidecar(got, side)
        assert got["kitti"] == (frames.out / f"{i}.txt").read_text(), i
        boxes += len(side["detections"])
    assert boxes >= min_boxes, "frames with detections compare values, not only empty lists"


def test_detect_equals_cu_detect_on_20_synthetic_frames(det, synth):
    check_frames(det, synth, min_boxes=20)


@needs_sample
def test_detect_equals_cu_detect_on_the_15_real_frames(det, real):
    check_frames(det, real, min_boxes=15)


def test_detect_file_and_write_are_cu_detect(det, synth, tmp_path):
    for i in synth.ids[:5]:
        side = json.loads((synth.out / f"{i}.json").read_text())
        got = det.detect_file(str(synth.velodyne(i)))
        assert got["sidecar"] == side, i
        assert set(got["times"]) >= {"read", "rpn graph", "rcnn graph"}
        r = det.write(synth.velodyne(i), tmp_path)
        assert (r["frame"], r["detections"]) == (i, len(side["detections"]))
        for ext in ("txt", "json"):
            assert (tmp_path / f"{i}.{ext}").read_bytes() == (synth.out / f"{i}.{ext}").read_bytes(), (i, ext)
        data = synth.velodyne(i).read_bytes()
        r = det.write(synth.velodyne(i), tmp_path / "from-bytes", calib_path=synth.calib(i), data=data)
        assert Path(r["json"]).read_bytes() == (synth.out / f"{i}.json").read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir() if p.is_file()) == sorted(
        f"{i}.{e}" for i in synth.ids[:5] for e in ("txt", "json")), "no temporary file is left"


def test_calib_as_dict_or_default_equals_the_file(det, synth):
    i = synth.ids[0]
    pts = read_points(synth.velodyne(i))
    want = det.detect(pts, calib=synth.calib(i))["sidecar"]["detections"]
    assert want, "a frame with detections"
    m = {}
    for line in synth.calib(i).read_text().splitlines():
        if ":" in line:
            k, v = line.split(":", 1)
            m[k] = np.array(v.split(), dtype=np.float64)
    calib = {"P2": m["P2"].reshape(3, 4), "R0_rect": m["R0_rect"].reshape(3, 3),
             "Tr_velo_to_cam": m["Tr_velo_to_cam"].reshape(3, 4)}
    assert det.detect(pts, calib=calib)["sidecar"]["detections"] == want
    # `cu synth` writes KITTI training frame 000001's calib, the default.
    assert det.detect(pts)["sidecar"]["detections"] == want
    # A strided view (every other point kept) detects like its contiguous copy.
    two = np.repeat(pts, 2, axis=0)[::2]
    assert not two.flags["C_CONTIGUOUS"]
    assert det.detect(two, calib=synth.calib(i))["sidecar"]["detections"] == want


def test_the_library_comes_from_the_onnxruntime_wheel(det):
    import importlib.util
    import os

    lib = onnxruntime_library()
    assert lib is not None and lib.name.startswith("libonnxruntime.so")
    assert Path(importlib.util.find_spec("onnxruntime").origin).parent in lib.parents
    assert os.environ["ORT_DYLIB_PATH"]
    assert "lite8k-roof5" in det.model and det.score_threshold > 0
    assert len(det.digest) == 64


@pytest.mark.parametrize("points, message", [
    (np.zeros((10, 4), dtype=np.float64), "expected a float32 numpy array of shape (N, 4)"),
    (np.zeros((10, 3), dtype=np.float32), "got a float32 array of shape (10, 3)"),
    (np.zeros((4,), dtype=np.float32), "shape (N, 4)"),
    ([[0.0, 0.0, 0.0, 0.0]], "got list"),
    (np.zeros((0, 4), dtype=np.float32), "empty scan"),
    (np.array([[1, 2, 3, 0]] * 3 + [[np.nan, 0, 0, 0]], dtype=np.float32), "point 3 has a non-finite value"),
    (np.array([[1, 2, np.inf, 0]], dtype=np.float32), "point 0 has a non-finite value"),
    (np.array([[-5.0, 0.0, 0.0, 0.5]] * 10, dtype=np.float32), "no point in the camera's field of view"),
])
def test_bad_points_raise_value_error(det, points, message):
    with pytest.raises(ValueError) as e:
        det.detect(points)
    assert message in str(e.value)


def test_bad_files_and_arguments_raise_value_error(det, synth, tmp_path):
    pts = read_points(synth.velodyne(synth.ids[0]))
    missing = tmp_path / "nope" / "000000.bin"
    cases = [
        (lambda: det.detect(pts, calib=tmp_path / "none.txt"), "none.txt"),
        (lambda: det.detect(pts, calib={"P2": np.eye(3, 4)}), "R0_rect"),
        (lambda: det.detect(pts, calib={"P2": np.eye(3), "R0_rect": np.eye(3), "Tr_velo_to_cam": np.eye(3, 4)}),
         "calib['P2']: expected shape (3, 4)"),
        (lambda: det.detect(pts, image_size=(-1, 375)), "image_size"),
        (lambda: det.detect(pts, image_size="big"), "image_size"),
        (lambda: det.detect_file(missing), str(missing)),
        (lambda: det.detect_file(synth.velodyne(synth.ids[0]), tmp_path / "no-calib.txt"), "no-calib.txt"),
        (lambda: det.write(missing, tmp_path), str(missing)),
        (lambda: det.write(synth.velodyne(synth.ids[0]), tmp_path, data=b"\0" * 17), "not a multiple of 16"),
        (lambda: det.write(synth.velodyne(synth.ids[0]), tmp_path, data=17), "data: expected bytes"),
        (lambda: cu_kitti.Detector(tmp_path / "no-bundle"), "no-bundle"),
        (lambda: cu_kitti.Detector(score_threshold=2.0), "score_threshold: must be in [0, 1], got 2"),
    ]
    broken = tmp_path / "velodyne" / "000000.bin"
    broken.parent.mkdir()
    broken.write_bytes(b"\0" * 20)
    cases.append((lambda: det.detect_file(broken, synth.calib(synth.ids[0])), "000000.bin"))
    bad_calib = tmp_path / "bad-calib.txt"
    bad_calib.write_text("P2: 1 2 3\n")
    cases.append((lambda: det.detect(pts, calib=bad_calib), "bad-calib.txt"))
    for call, message in cases:
        with pytest.raises(ValueError) as e:
            call()
        assert message in str(e.value), (message, str(e.value))
    assert not any(tmp_path.glob("*.json")), "nothing is written for a frame that fails"


def test_detection_releases_the_gil(det, synth):
    pts = read_points(synth.velodyne(synth.ids[0]))
    done = threading.Event()

    def work():
        for _ in range(3):
            det._native.detect_points(pts)
        done.set()

    t = threading.Thread(target=work)
    t0 = time.perf_counter()
    t.start()
    ticks = 0
    while not done.is_set():
        ticks += 1
        time.sleep(0)
    t.join()
    elapsed = time.perf_counter() - t0
    # With the GIL held the main thread would run only between the three calls: a few ticks
    # each. Released, it ticks all through them; how many depends on the cores ORT leaves it
    # (1860 in 0.17 s with a build beside it, far more on a quiet machine), so the bound sits
    # far from both.
    assert ticks > 200, (ticks, elapsed)
