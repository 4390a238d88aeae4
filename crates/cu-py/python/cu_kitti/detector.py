"""Detection from Python: :class:`Detector`, cu-infer's detector (the code path of ``cu detect``).

The ONNX Runtime library comes from the ``onnxruntime`` wheel (a dependency of this package):
:func:`onnxruntime_library` finds ``libonnxruntime.so`` inside the installed package without
importing it, and the native module loads it (once a process) through ``ORT_DYLIB_PATH``, as
``cu`` itself does. A user's own ``ORT_DYLIB_PATH`` is respected.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
from pathlib import Path

import numpy as np

from . import _native

__all__ = ["Detector", "BOX_FIELDS", "VARIANCE_FIELDS", "detections_arrays", "onnxruntime_library"]

#: The columns of ``box`` (KITTI camera rect: bottom-face centre x y z, height, width,
#: length, yaw), the sidecar's ``box`` keys in order; also the order of every covariance.
BOX_FIELDS = ("x", "y", "z", "h", "w", "l", "ry")
#: The columns of ``pairs_variances`` and the calibrated variances (the sidecar's keys).
VARIANCE_FIELDS = BOX_FIELDS


def onnxruntime_library():
    """``libonnxruntime.so*`` inside the installed ``onnxruntime`` package (its ``capi``
    directory), found without importing it; ``None`` when the package is not installed or
    holds no such file."""
    try:
        spec = importlib.util.find_spec("onnxruntime")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    for loc in spec.submodule_search_locations:
        capi = Path(loc) / "capi"
        found = sorted(p for p in capi.glob("libonnxruntime.so*") if p.is_file()) if capi.is_dir() else []
        # libonnxruntime.so.<version> (the wheel's name) or libonnxruntime.so; not the
        # providers' libraries (libonnxruntime_providers_*.so).
        if found:
            return found[-1]
    return None


def _use_onnxruntime_wheel():
    """Points ``ORT_DYLIB_PATH`` at the onnxruntime wheel's library unless it is set."""
    if os.environ.get("ORT_DYLIB_PATH"):
        return
    lib = onnxruntime_library()
    if lib is not None:
        os.environ["ORT_DYLIB_PATH"] = str(lib)


def _nan_rows(rows, shape):
    """A float64 array of ``rows`` (each ``None`` or nested lists of ``shape``), NaN for ``None``."""
    out = np.full((len(rows),) + shape, math.nan, dtype=np.float64)
    for i, r in enumerate(rows):
        if r is not None:
            out[i] = r
    return out


def _variances(rows):
    return _nan_rows([None if r is None else [r[k] for k in VARIANCE_FIELDS] for r in rows], (7,))


def detections_arrays(sidecar: dict) -> dict:
    """The detections of a sidecar (the dict of ``cu detect``'s ``<id>.json``) as numpy
    arrays, one row per detection, with the sidecar's field names:

    - ``class`` (str), ``score`` (float32), ``box`` (N, 7) in :data:`BOX_FIELDS` order,
      ``alpha`` (N,), ``bbox`` (N, 4) ``x1 y1 x2 y2`` (NaN where the sidecar has ``null``),
      ``corners`` (N, 8, 3);
    - for a ``corners24`` bundle: ``log_scales`` (N, 24, float32), ``scales`` and
      ``corner_variances`` (N, 8, 3), ``pairs_variances`` (N, 7) with ``pairs_y_center``
      (N,), ``wls_covariance`` (N, 7, 7) (NaN rows where a recovery failed); and, when the
      bundle is calibrated, ``calibrated``: a dict of ``method`` (str), ``recovered_variances``
      and ``variances`` (N, 7), ``covariance`` (N, 7, 7), ``scales`` (N, 8, 3);
    - for a ``box7`` bundle: ``log_scales`` (N, 7, float32).

    float64 values are the sidecar's to the bit, float32 ones (``score``, ``log_scales``)
    the network's.
    """
    dets = sidecar["detections"]
    n = len(dets)
    out = {
        "class": np.array([d["class"] for d in dets], dtype=str),
        "score": np.array([d["score"] for d in dets], dtype=np.float32),
        "box": np.array([[d["box"][k] for k in BOX_FIELDS] for d in dets], dtype=np.float64).reshape(n, 7),
        "alpha": np.array([d["alpha"] for d in dets], dtype=np.float64),
        "bbox": _nan_rows([d["bbox"] for d in dets], (4,)),
        "corners": np.array([d["corners"] for d in dets], dtype=np.float64).reshape(n, 8, 3),
    }
    layout = sidecar.get("log_scales", "corners24")
    if layout == "corners24":
        out["log_scales"] = np.array([d["log_scales"] for d in dets], dtype=np.float32).reshape(n, 24)
        out["scales"] = np.array([d["scales"] for d in dets], dtype=np.float64).reshape(n, 8, 3)
        out["corner_variances"] = np.array([d["corner_variances"] for d in dets], dtype=np.float64).reshape(n, 8, 3)
        pairs = [d.get("pairs_variances") for d in dets]
        out["pairs_variances"] = _variances(pairs)
        out["pairs_y_center"] = _nan_rows([None if p is None else p["y_center"] for p in pairs], ())
        out["wls_covariance"] = _nan_rows([d.get("wls_covariance") for d in dets], (7, 7))
        cal = [d.get("calibrated") for d in dets]
        if (sidecar.get("calibration") or {}).get("applied") or any(c is not None for c in cal):
            out["calibrated"] = {
                "method": np.array(["" if c is None else c["method"] for c in cal], dtype=str),
                "recovered_variances": _variances([None if c is None else c["recovered_variances"] for c in cal]),
                "variances": _variances([None if c is None else c["variances"] for c in cal]),
                "covariance": _nan_rows([None if c is None else c["covariance"] for c in cal], (7, 7)),
                "scales": _nan_rows([None if c is None else c["scales"] for c in cal], (8, 3)),
            }
    elif layout == "box7":
        out["log_scales"] = np.array([d["log_scales"] for d in dets], dtype=np.float32).reshape(n, 7)
    return out


def _result(native_out) -> dict:
    text, kitti, times = native_out
    side = json.loads(text)
    out = detections_arrays(side)
    out["sidecar"] = side
    out["kitti"] = kitti
    out["times"] = dict(times)
    return out


def _calib_text(calib: dict) -> str:
    """A KITTI calib file's text of ``{"P2": (3, 4), "R0_rect": (3, 3), "Tr_velo_to_cam": (3, 4)}``
    (``repr`` of each value, so the file parses back to the same float64 values)."""
    lines = []
    for key, shape in (("P2", (3, 4)), ("R0_rect", (3, 3)), ("Tr_velo_to_cam", (3, 4))):
        if key not in calib:
            raise ValueError(f"calib: the dict has no {key!r} (needs P2 (3, 4), R0_rect (3, 3), Tr_velo_to_cam (3, 4))")
        try:
            m = np.asarray(calib[key], dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"calib[{key!r}]: expected numbers, got {calib[key]!r}") from None
        if m.shape != shape:
            raise ValueError(f"calib[{key!r}]: expected shape {shape}, got {m.shape}")
        if not np.isfinite(m).all():
            raise ValueError(f"calib[{key!r}]: has a non-finite value")
        lines.append(f"{key}: " + " ".join(repr(float(v)) for v in m.ravel()))
    return "\n".join(lines) + "\n"


def _path(p, what):
    if isinstance(p, (str, os.PathLike)):
        return os.fspath(p)
    raise ValueError(f"{what}: expected a path (str or os.PathLike), got {type(p).__name__}")


class Detector:
    """cu's LiDAR 3D detector: a model bundle through ONNX Runtime, the code path of
    ``cu detect`` (cu-infer's detector, pre- and post-processing, sidecar), one frame at a
    time. Detection releases the GIL, so threads or processes can share the cores; one
    detector holds one ONNX Runtime session pair with one thread.

    ``bundle``: a bundle directory (``model.json``, ``rpn.onnx``, ``rcnn.onnx``), or ``None``
    for the bundle embedded in ``cu``. ``score_threshold``: keep detections with at least
    this score (default: the bundle's).

    Bad input raises ``ValueError`` naming what is wrong (an array's dtype or shape, a
    non-finite point, a missing or malformed file); ONNX Runtime that cannot be loaded or
    fails raises ``RuntimeError``; results that cannot be written raise ``OSError``.
    """

    def __init__(self, bundle=None, score_threshold=None):
        _use_onnxruntime_wheel()
        if bundle is not None:
            bundle = _path(bundle, "bundle")
            if not Path(bundle).is_dir():
                raise ValueError(f"bundle: not a directory: {bundle}")
        if score_threshold is not None:
            score_threshold = float(score_threshold)
        self._native = _native.Detector(bundle, score_threshold)

    @property
    def model(self) -> str:
        """The bundle as ``cu detect`` names it (its ``model:`` line)."""
        return self._native.model

    @property
    def note(self):
        """The bundle's note on its uncertainty (``cu detect``'s ``cu: note:``), or ``None``."""
        return self._native.note

    @property
    def source(self) -> str:
        """The bundle directory, or the embedded bundle's name."""
        return os.fspath(self._native.source)

    @property
    def digest(self) -> str:
        """The bundle digest every sidecar records (``model.digest.bundle``)."""
        return self._native.digest

    @property
    def score_threshold(self) -> float:
        """The score threshold in use."""
        return self._native.score_threshold

    def __repr__(self):
        return f"Detector({self.model})"

    def detect(self, points, calib=None, image_size=None) -> dict:
        """Detects one scan given as an ``(N, 4)`` float32 numpy array (velodyne x forward,
        y left, z up in metres, reflectance), as ``cu detect`` detects a ``.bin`` file of
        the same points.

        ``calib``: the path of a KITTI calib file, a dict of ``P2`` (3, 4), ``R0_rect``
        (3, 3) and ``Tr_velo_to_cam`` (3, 4), or ``None`` for KITTI training frame 000001's
        calibration (the one ``cu synth`` writes). ``image_size``: image 2's ``(width,
        height)`` in pixels, which bounds the field of view (default: the bundle's, what
        ``cu detect`` uses for a scan with no image beside it).

        Returns :func:`detections_arrays` of the frame's sidecar, plus ``sidecar`` (the
        sidecar itself as a dict, whose ``velodyne`` is ``<points>``), ``kitti`` (the KITTI
        result file's text) and ``times`` (milliseconds per stage).
        """
        kw = {}
        if calib is None:
            pass
        elif isinstance(calib, dict):
            kw["calib_text"] = _calib_text(calib)
        else:
            kw["calib_path"] = _path(calib, "calib")
        if image_size is not None:
            try:
                w, h = image_size
                kw["image_size"] = (float(w), float(h))
            except (TypeError, ValueError):
                raise ValueError(f"image_size: expected (width, height), got {image_size!r}") from None
        if not isinstance(points, np.ndarray):
            raise ValueError(f"points: expected a float32 numpy array of shape (N, 4), got {type(points).__name__}")
        return _result(self._native.detect_points(points, **kw))

    def detect_file(self, bin_path, calib_path=None) -> dict:
        """Detects a velodyne ``.bin`` file exactly as ``cu detect`` does: the calib
        ``calib_path`` (default: ``.../calib/<id>.txt`` beside ``.../velodyne/<id>.bin``),
        the size of ``.../image_2/<id>.png`` when there is one. Returns what :meth:`detect`
        returns (the sidecar equals the one ``cu detect`` writes)."""
        calib = None if calib_path is None else _path(calib_path, "calib_path")
        return _result(self._native.detect_file(_path(bin_path, "bin_path"), calib))

    def write(self, bin_path, out_dir, calib_path=None, data=None) -> dict:
        """Detects a velodyne ``.bin`` file and writes ``<out_dir>/<id>.txt`` (KITTI result)
        and ``<out_dir>/<id>.json`` (sidecar) exactly as ``cu detect --out out_dir`` does,
        each atomically (a temporary file renamed), creating ``out_dir``.

        ``data``: the file's bytes when they were read already (by Ray Data, say); the
        calib and the image are still found beside ``bin_path``, which names the frame.
        Returns ``frame``, ``detections``, ``kitti_lines`` (detections with a 2D box),
        ``kitti`` and ``json`` (the paths written) and ``times`` (milliseconds per stage).
        """
        calib = None if calib_path is None else _path(calib_path, "calib_path")
        if data is not None and not isinstance(data, bytes):
            if isinstance(data, (bytearray, memoryview)):
                data = bytes(data)
            else:
                raise ValueError(f"data: expected bytes, got {type(data).__name__}")
        out = self._native.write(_path(bin_path, "bin_path"), _path(out_dir, "out_dir"), calib, data)
        out["kitti"] = os.fspath(out["kitti"])
        out["json"] = os.fspath(out["json"])
        out["times"] = dict(out["times"])
        return out
