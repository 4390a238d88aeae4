"""Parity fixture for cu-infer: what the PyTorch pipeline of ``cumodels`` gives on a few frames
with the weights of the untrained test bundle ``crates/cu-infer/tests/data/random-lite``
(``torch.manual_seed(0)``, as ``cumodels.export --random --config lite --seed 0``; the script
checks that ORT on the bundle's graphs agrees).

    .venv/bin/python models/scripts/parity_fixture.py --out crates/cu-infer/tests/data/parity
    .venv/bin/python models/scripts/parity_fixture.py --out /tmp/parity-real \
        --kitti ../shared/kitti-sample --split val          # the 15 real frames, full scans
    .venv/bin/python models/scripts/parity_fixture.py --bundle models/lite8k-roof5 \
        --out crates/cu-infer/tests/data/parity-lite8k-roof5 \
        --kitti crates/cu-infer/tests/data/parity --split parity   # a committed bundle (each has one)

A bundle with PyTorch weights beside it (``<bundle>/torch/{rpn,rcnn}.pt``, as every bundle
committed under ``models/``) is run with those weights; one without, with the seeded
initialisation.

Proposals use ``proposals_stable`` (``train.proposals`` with equal scores ordered by point
index; ``train_detect_same`` records whether ``train.detect`` with ``torch.topk`` happened to
agree). The first form writes a KITTI-layout root (``training/{velodyne,calib}``, ``ImageSets/parity.txt``)
of three small frames (a real KITTI scan of ../shared/kitti-sample reduced to its front half and
every 4th point; a toy scene of ``cumodels.toydata``; the toy scene thinned to 400 points, below
the point budget) and ``expected.json``. The second form writes only ``expected.json`` for the
frames of ``--kitti``'s split (not committed; ``CU_PARITY_DIR`` points the Rust test at it).

Per frame ``expected.json`` holds: the number of FOV points, sha256 digests of the sampled
points (f32 LE) and of every index input (i64 / f32 LE) of both graphs, the RPN proposals after
NMS, the RCNN outputs of every non-empty ROI, and the final detections (``train.detect``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch

from cumodels import pipeline, toydata
from cumodels.config import load_config
from cumodels.data import KittiDataset
from cumodels.layout import KittiRoot
from cumodels.export import RPNExport
from cumodels import geometry
from cumodels.losses import decode_rpn
from cumodels.train import build_models, detect, mean_hwl, rpn_forward, rpn_sample

REPO = Path(__file__).resolve().parents[2]


def sha(a: np.ndarray, dtype) -> str:
    return hashlib.sha256(np.ascontiguousarray(np.asarray(a).astype(dtype)).astype(dtype).tobytes()).hexdigest()


def make_small_root(root: Path, kitti: Path) -> list[str]:
    out, real = KittiRoot(root), KittiRoot(kitti)
    for d in (out.velodyne_dir, out.calib_dir, out.splits_dir):
        d.mkdir(parents=True)
    ids = ["000001", "100000", "100001"]
    raw = np.fromfile(real.velodyne("000001"), dtype=np.float32).reshape(-1, 4)
    front = raw[raw[:, 0] > 0][::4]
    front.astype(np.float32).tofile(out.velodyne("000001"))
    shutil.copy(real.calib("000001"), out.calib("000001"))
    with tempfile.TemporaryDirectory() as d:
        toydata.write_dataset(Path(d), frames=1, seed=0)
        src = KittiRoot(d)
        toy_id = sorted(p.stem for p in src.velodyne_dir.glob("*.bin"))[0]
        toy = np.fromfile(src.velodyne(toy_id), dtype=np.float32).reshape(-1, 4)
        toy.tofile(out.velodyne("100000"))
        toy[:: max(1, len(toy) // 400)][:400].tofile(out.velodyne("100001"))
        for i in ids[1:]:
            shutil.copy(src.calib(toy_id), out.calib(i))
    out.split_list("parity").write_text("".join(i + "\n" for i in ids))
    return ids


def proposals_stable(cfg, pts, cls, reg):
    """``cumodels.train.proposals`` (inference) with a defined order among equal scores: the
    ``pre`` best by score, equal scores by lower point index (``torch.topk`` leaves that order
    unspecified, and an untrained RPN gives many equal scores)."""
    nms = cfg.rpn.nms_test
    scores = torch.sigmoid(cls)
    s_np = scores.numpy()
    k = min(nms.pre, len(s_np))
    top = torch.as_tensor(np.lexsort((np.arange(len(s_np)), -s_np))[:k])
    boxes = decode_rpn(cfg, pts[top], reg[top], mean_hwl(cfg))
    b, s = boxes.double().numpy(), scores[top].numpy()
    keep = geometry.nms_bev(b, s, nms.thresh, nms.post)
    return b[keep], s[keep]


def frame_record(cfg, rpn, rcnn, frame) -> dict:
    s = rpn_sample(cfg, frame, None)
    rec: dict = {"id": frame.id, "n_fov": int(len(frame.points)), "points_sha256": sha(s["points"], "<f4")}
    idx = {}
    for l, (c, gs) in enumerate(s["idx"]["sa"]):
        idx[f"sa{l}_centers"] = sha(c, "<i8")
        for j, g in enumerate(gs):
            idx[f"sa{l}_group{j}"] = sha(g, "<i8")
    for k, (i, w) in enumerate(s["idx"]["fp"]):
        idx[f"fp{k}_idx"], idx[f"fp{k}_weight"] = sha(i, "<i8"), sha(w, "<f4")
    rec["rpn_index_sha256"] = idx
    rec["sa0_centers_head"] = [int(v) for v in s["idx"]["sa"][0][0][:32]]
    with torch.no_grad():
        pts, (feat, cls, reg) = rpn_forward(rpn, [s])
    rec["rpn_cls_head"] = [float(v) for v in cls[0][:32]]
    props, pscores = proposals_stable(cfg, pts[0], cls[0], reg[0])
    rec["proposals"] = props.tolist()
    rec["proposal_scores"] = [float(v) for v in pscores]
    pooled, empty, sa = pipeline.rcnn_inputs(cfg, s["points"], props)
    keep = ~empty
    rec["rcnn_empty"] = [bool(v) for v in empty]
    rcnn_idx = {"pooled_idx": sha(pooled[keep], "<i8")}
    for l, (c, g) in enumerate(sa):
        rcnn_idx[f"rsa{l}_centers"] = sha(c[keep], "<i8")
        rcnn_idx[f"rsa{l}_group"] = sha(g[keep], "<i8")
    rec["rcnn_index_sha256"] = rcnn_idx
    if keep.any():
        with torch.no_grad():
            out = rcnn(
                pts.reshape(-1, 3), feat.reshape(-1, feat.shape[-1]), torch.sigmoid(cls).reshape(-1),
                torch.as_tensor(props[keep], dtype=torch.float32), torch.as_tensor(pooled[keep]),
                [(torch.as_tensor(c[keep]), torch.as_tensor(g[keep])) for c, g in sa],
            )
        rc, _, ls, bx = out
        rec["rcnn_scores"] = torch.sigmoid(rc).tolist()
        rec["rcnn_boxes"] = bx.double().tolist()
        rec["rcnn_log_scales"] = ls.tolist()
    else:
        rec["rcnn_scores"], rec["rcnn_boxes"], rec["rcnn_log_scales"] = [], [], []
    # train.detect's final step on these proposals
    r = cfg.rcnn
    score = np.asarray(rec["rcnn_scores"], dtype=np.float32)
    boxes = np.asarray(rec["rcnn_boxes"], dtype=np.float64).reshape(-1, 7)
    log_scales = np.asarray(rec["rcnn_log_scales"], dtype=np.float32).reshape(-1, 24)
    m = score >= r.score_thresh
    boxes, scores, log_scales = boxes[m], score[m], log_scales[m]
    fin = geometry.nms_bev(boxes, scores, r.nms_thresh, r.final_max_boxes)
    boxes, scores, log_scales = boxes[fin], scores[fin], log_scales[fin]
    tb, ts, _ = detect(cfg, rpn, rcnn, frame)
    rec["train_detect_same"] = bool(tb.shape == boxes.shape and np.allclose(tb, boxes) and np.allclose(ts, scores))
    rec["detections"] = {"boxes": boxes.tolist(), "scores": [float(v) for v in scores], "log_scales": log_scales.tolist()}
    return rec, s


def ort_check(bundle: Path, rpn, cfg, s) -> float:
    """Max abs difference of the bundle's rpn.onnx to the seeded torch RPN on one frame."""
    import onnxruntime as ort

    feeds = {"points": s["points"].astype(np.float32)}
    for l, (c, gs) in enumerate(s["idx"]["sa"]):
        feeds[f"sa{l}_centers"] = c
        for j, g in enumerate(gs):
            feeds[f"sa{l}_group{j}"] = g
    for k, (i, w) in enumerate(s["idx"]["fp"]):
        feeds[f"fp{k}_idx"], feeds[f"fp{k}_weight"] = i, w
    sess = ort.InferenceSession(str(bundle / "rpn.onnx"), providers=["CPUExecutionProvider"])
    got = sess.run(["rpn_cls", "rpn_reg"], feeds)
    with torch.no_grad():
        _, cls, reg = RPNExport(rpn, cfg)(*[torch.as_tensor(v) for v in feeds.values()])
    return float(max(np.abs(got[0] - cls.numpy()).max(), np.abs(got[1] - reg.numpy()).max()))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--kitti", type=Path, help="a KITTI-layout root: record its split's full frames instead")
    ap.add_argument("--split", default="val")
    ap.add_argument("--bundle", type=Path, default=REPO / "crates" / "cu-infer" / "tests" / "data" / "random-lite")
    a = ap.parse_args()
    a.bundle = a.bundle.resolve()
    torch.set_num_threads(2)
    model = json.loads((a.bundle / "model.json").read_text())
    cfg = load_config(model["config"])
    torch.manual_seed(0)
    rpn, rcnn = build_models(cfg)
    weights = a.bundle / "torch"
    if (weights / "rpn.pt").exists():
        # a trained bundle ships its PyTorch weights beside the graphs
        rpn.load_state_dict(torch.load(weights / "rpn.pt", map_location="cpu", weights_only=True))
        rcnn.load_state_dict(torch.load(weights / "rcnn.pt", map_location="cpu", weights_only=True))
    rpn.eval()
    rcnn.eval()
    a.out.mkdir(parents=True, exist_ok=True)
    if a.kitti:
        root, split = a.kitti, a.split
    else:
        root, split = a.out, "parity"
        k = KittiRoot(a.out)
        if k.training_dir.exists():
            shutil.rmtree(k.training_dir)
            shutil.rmtree(k.splits_dir)
        make_small_root(a.out, REPO.parent / "shared" / "kitti-sample")
    ds = KittiDataset(root, split, cfg, require_labels=False)
    frames, diff = [], 0.0
    for i in range(len(ds)):
        f = ds.load(i)
        rec, s = frame_record(cfg, rpn, rcnn, f)
        diff = max(diff, ort_check(a.bundle, rpn, cfg, s))
        frames.append(rec)
        print(f"{f.id}: {rec['n_fov']} FOV points, {len(rec['proposals'])} proposals, "
              f"{len(rec['detections']['scores'])} detections")
    if diff > 1e-4:
        raise SystemExit(f"the torch RPN does not match {a.bundle}/rpn.onnx (max abs diff {diff})")
    out = {"bundle": str(a.bundle.relative_to(REPO)) if a.bundle.is_relative_to(REPO) else str(a.bundle),
           "bundle_sha256": model["sha256"], "torch": torch.__version__, "ort_vs_torch_rpn_max_abs_diff": diff,
           "frames": frames}
    (a.out / "expected.json").write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {a.out}/expected.json (ORT vs torch RPN max abs diff {diff:.3g})")


if __name__ == "__main__":
    main()
