"""Export a run to a model bundle: ``python -m cumodels.export RUN_DIR --out models/<name>/``.

Writes ``rpn.onnx``, ``rcnn.onnx`` (standard operators only, opset 17, IR version 8) and
``model.json`` (the contract with cu-infer), then runs both graphs in ONNX Runtime on sample
inputs built from a toy frame with the reference index ops and prints the max abs difference
to PyTorch. ``--random --config lite --seed 0`` exports an untrained model instead of a run;
``--migrate --out models/<name>/`` upgrades an older bundle's ``model.json`` in place;
``--rebuild --out models/<name>/`` exports its graphs again from its ``torch/`` weights.

The graphs are those of ``cumodels.fuse`` (BatchNorm folded in, each set abstraction's bias and
ReLU after its max, its first layer per point): the same function with less work, measured
against the unfused PyTorch modules. ``--no-fuse`` exports the training modules as they are.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import tempfile
from pathlib import Path

import numpy as np
import torch
from torch import nn

from . import geometry, pipeline, toydata
from .config import NetConfig, load_config, reg_channels
from .schema import to_json
from .losses import STAGE2_LOSSES, bin_layout
from .fuse import DESCRIPTION as FUSE_DESCRIPTION
from .fuse import fuse
from .provenance import portable_meta
from .train import build_models, rpn_sample, sample_rois

FORMAT_VERSION = 2
# What each stage-2 loss trains the 24 log-scale outputs to mean (model.json rcnn.log_scales;
# cu_core::sidecar::LogScaleLayout); None: an untrained bundle.
LOG_SCALES = {"corner-laplace": "corners24", "laplace": "box7", "l1": "untrained", "corner-l1": "untrained",
              None: "untrained"}
OPSET = 17
IR_VERSION = 8  # ONNX Runtime 1.31 reads IR <= 13; opset 17 needs IR >= 8.
ALLOWED_OPS = {
    "Add", "Sub", "Mul", "Div", "MatMul", "Gemm", "Relu", "ReduceMax", "ReduceSum", "Concat",
    "Gather", "Reshape", "Unsqueeze", "Squeeze", "Shape", "Constant", "ConstantOfShape", "Range",
    "Slice", "Cast", "Sqrt", "Exp", "Log", "Sin", "Cos", "Neg", "Transpose", "Expand",
    "BatchNormalization", "Identity", "Flatten", "Equal", "Where", "Sigmoid", "Pow",
}


class RPNExport(nn.Module):
    def __init__(self, rpn, cfg: NetConfig):
        super().__init__()
        self.rpn, self.use_intensity = rpn, cfg.points.use_intensity
        self.nscale = [len(sa.radius) for sa in cfg.rpn.sa]

    def forward(self, points, *args):
        args = list(args)
        inten = args.pop(0).unsqueeze(0) if self.use_intensity else None
        sa = []
        for ns in self.nscale:
            c = args.pop(0).unsqueeze(0)
            g = [args.pop(0).unsqueeze(0) for _ in range(ns)]
            sa.append((c, g))
        fp = []
        for _ in self.nscale:
            i = args.pop(0).unsqueeze(0)
            w = args.pop(0).unsqueeze(0)
            fp.append((i, w))
        feat, cls, reg = self.rpn(points.unsqueeze(0), inten, sa, fp)
        return feat[0], cls[0], reg[0]


class RCNNExport(nn.Module):
    def __init__(self, rcnn, n_sa):
        super().__init__()
        self.rcnn, self.n_sa = rcnn, n_sa

    def forward(self, points, point_features, point_scores, rois, pooled_idx, *sa):
        pairs = [(sa[2 * i], sa[2 * i + 1]) for i in range(self.n_sa)]
        return self.rcnn(points, point_features, point_scores, rois, pooled_idx, pairs)


def rpn_io(cfg: NetConfig, c_feat: int):
    n = cfg.points.num_points
    ins = [("points", "float32", [n, 3])]
    if cfg.points.use_intensity:
        ins.append(("intensity", "float32", [n, 1]))
    prev = n
    levels = [n]
    for l, sa in enumerate(cfg.rpn.sa):
        ins.append((f"sa{l}_centers", "int64", [sa.npoint]))
        for s, k in enumerate(sa.nsample):
            ins.append((f"sa{l}_group{s}", "int64", [sa.npoint, k]))
        prev = sa.npoint
        levels.append(prev)
    for k in range(len(cfg.rpn.fp)):
        ins.append((f"fp{k}_idx", "int64", [levels[k], 3]))
        ins.append((f"fp{k}_weight", "float32", [levels[k], 3]))
    outs = [("point_features", "float32", [n, c_feat]), ("rpn_cls", "float32", [n]),
            ("rpn_reg", "float32", [n, reg_channels(cfg)])]
    return ins, outs


def rcnn_io(cfg: NetConfig, c_feat: int):
    n, p = cfg.points.num_points, cfg.rcnn.num_points
    ins = [("points", "float32", [n, 3]), ("point_features", "float32", [n, c_feat]),
           ("point_scores", "float32", [n]), ("rois", "float32", ["R", 7]), ("pooled_idx", "int64", ["R", p])]
    for l, sa in enumerate(cfg.rcnn.sa):
        if sa.npoint == -1:
            break
        ins.append((f"rsa{l}_centers", "int64", ["R", sa.npoint]))
        ins.append((f"rsa{l}_group", "int64", ["R", sa.npoint, sa.nsample]))
    outs = [("rcnn_cls", "float32", ["R"]), ("box_residual", "float32", ["R", 7]),
            ("log_scales", "float32", ["R", 24]), ("boxes", "float32", ["R", 7])]
    return ins, outs


def sample_inputs(cfg: NetConfig, rpn, seed: int = 0):
    """Realistic feeds for both graphs from a toy frame (reference index ops)."""
    with tempfile.TemporaryDirectory() as d:
        toydata.write_dataset(Path(d), frames=1, seed=seed)
        from .data import KittiDataset

        frame = KittiDataset(d, "train", cfg).load(0)
    s = rpn_sample(cfg, frame, None)
    feeds = {"points": s["points"].astype(np.float32)}
    if cfg.points.use_intensity:
        feeds["intensity"] = s["intensity"][:, None].astype(np.float32)
    for l, (c, gs) in enumerate(s["idx"]["sa"]):
        feeds[f"sa{l}_centers"] = c
        for j, g in enumerate(gs):
            feeds[f"sa{l}_group{j}"] = g
    for k, (i, w) in enumerate(s["idx"]["fp"]):
        feeds[f"fp{k}_idx"], feeds[f"fp{k}_weight"] = i, w
    rpn.eval()
    with torch.no_grad():
        feat, cls, reg = RPNExport(rpn, cfg)(*[torch.as_tensor(v) for v in feeds.values()])
    rng = np.random.default_rng(seed)
    rois, _, _ = sample_rois(cfg, np.zeros((0, 7)), frame.boxes, rng)
    rois = rois[: max(3, min(len(rois), 12))]
    pooled, empty, sa = pipeline.rcnn_inputs(cfg, s["points"], rois)
    r_feeds = {"points": feeds["points"], "point_features": feat.numpy(),
               "point_scores": torch.sigmoid(cls).numpy(), "rois": rois.astype(np.float32), "pooled_idx": pooled}
    for l, (c, g) in enumerate(sa):
        r_feeds[f"rsa{l}_centers"], r_feeds[f"rsa{l}_group"] = c, g
    return feeds, r_feeds


def _export(module, feeds: dict, outs, path: Path, dynamic: dict | None):
    import onnx

    args = tuple(torch.as_tensor(v) for v in feeds.values())
    torch.onnx.export(
        module, args, str(path), input_names=list(feeds), output_names=[o[0] for o in outs],
        opset_version=OPSET, dynamic_axes=dynamic, do_constant_folding=True, dynamo=False,
    )
    m = onnx.load(str(path))
    m.ir_version = IR_VERSION
    m.producer_name = "cumodels"
    ops = {n.op_type for n in m.graph.node}
    bad = ops - ALLOWED_OPS
    if bad:
        raise RuntimeError(f"{path.name}: non-standard or unexpected ops {sorted(bad)}")
    onnx.checker.check_model(m)
    onnx.save(m, str(path))
    return sorted(ops)


def parity(module, feeds: dict, path: Path, out_names) -> dict:
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 2
    sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    got = sess.run(out_names, feeds)
    with torch.no_grad():
        ref = module(*[torch.as_tensor(v) for v in feeds.values()])
    return {n: float(np.max(np.abs(g - r.numpy()))) if g.size else 0.0 for n, g, r in zip(out_names, got, ref)}


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def export_graphs(cfg: NetConfig, rpn, rcnn, out: Path, seed: int = 0, fused: bool = True) -> dict:
    """Writes ``out/rpn.onnx`` and ``out/rcnn.onnx``; returns model.json's graph-dependent keys
    (``tensors``, ``onnx``, ``parity_max_abs_diff``, ``sha256``). ``fused``: the graphs of
    ``cumodels.fuse`` (the same function, less work); the parity is always measured against the
    unfused eval-mode PyTorch modules."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rpn.eval()
    rcnn.eval()
    feeds, r_feeds = sample_inputs(cfg, rpn, seed)
    rpn_in, rpn_out = rpn_io(cfg, rpn.cout)
    rcnn_in, rcnn_out = rcnn_io(cfg, rpn.cout)
    assert [n for n, _, _ in rpn_in] == list(feeds), (list(feeds), rpn_in)
    assert [n for n, _, _ in rcnn_in] == list(r_feeds)
    n_sa = sum(1 for sa in cfg.rcnn.sa if sa.npoint != -1)
    rpn_m, rcnn_m = RPNExport(rpn, cfg).eval(), RCNNExport(rcnn, n_sa).eval()
    if fused:
        rpn_g, rcnn_g = RPNExport(fuse(rpn), cfg).eval(), RCNNExport(fuse(rcnn), n_sa).eval()
    else:
        rpn_g, rcnn_g = rpn_m, rcnn_m
    ops_rpn = _export(rpn_g, feeds, rpn_out, out / "rpn.onnx", None)
    dyn = {n: {0: "R"} for n, _, shape in rcnn_in + rcnn_out if shape and shape[0] == "R"}
    ops_rcnn = _export(rcnn_g, r_feeds, rcnn_out, out / "rcnn.onnx", dyn)
    diff_rpn = parity(rpn_m, feeds, out / "rpn.onnx", [o[0] for o in rpn_out])
    diff_rcnn = parity(rcnn_m, r_feeds, out / "rcnn.onnx", [o[0] for o in rcnn_out])
    # a different ROI count than the one traced, to prove the dynamic axis
    sub = {k: (v[:2] if k in {n for n, _, s in rcnn_in if s[0] == "R"} else v) for k, v in r_feeds.items()}
    diff_rcnn_r2 = parity(rcnn_m, sub, out / "rcnn.onnx", [o[0] for o in rcnn_out])
    tensors = lambda io: [{"name": n, "dtype": d, "shape": s} for n, d, s in io]  # noqa: E731
    onnx_meta = {"opset": OPSET, "ir_version": IR_VERSION, "ops": {"rpn": ops_rpn, "rcnn": ops_rcnn}}
    if fused:
        onnx_meta["rewrites"] = FUSE_DESCRIPTION
    return {
        "tensors": {"rpn": {"inputs": tensors(rpn_in), "outputs": tensors(rpn_out)},
                    "rcnn": {"inputs": tensors(rcnn_in), "outputs": tensors(rcnn_out)}},
        "onnx": onnx_meta,
        "parity_max_abs_diff": {"rpn": diff_rpn, "rcnn": diff_rcnn, "rcnn_R2": diff_rcnn_r2},
        "sha256": {"rpn.onnx": sha256(out / "rpn.onnx"), "rcnn.onnx": sha256(out / "rcnn.onnx")},
    }


def export_bundle(cfg: NetConfig, rpn, rcnn, out: Path, meta: dict, seed: int = 0, fused: bool = True) -> dict:
    out = Path(out)
    graphs = export_graphs(cfg, rpn, rcnn, out, seed, fused)
    r, p = cfg.rcnn, cfg.points
    lay = bin_layout(cfg)
    if meta.get("loss") not in LOG_SCALES:
        raise ValueError(f"unknown stage-2 loss {meta.get('loss')!r}: one of {sorted(STAGE2_LOSSES)} or None")
    log_scales = LOG_SCALES[meta.get("loss")]
    model = {
        "format_version": FORMAT_VERSION,
        "config_name": cfg.name,
        "config": cfg.to_dict(),
        "class_names": list(cfg.classes),
        "mean_size_hwl": to_json(cfg.mean_size_hwl),
        "frame": "camera rect (x right, y down, z forward), KITTI boxes: bottom-centre location, h w l, ry",
        "points": {
            "num_points": p.num_points,
            "use_intensity": p.use_intensity,
            "sampling": ("n_in >= N: floor(i * n_in / N); n_in < N: i % n_in (index_ops.subsample_points), over FOV-cropped points in file order"
                         if p.keep_beyond is None else
                         f"every FOV point of rect z >= {p.keep_beyond} m kept, the nearer ones thinned by "
                         "index_ops.subsample_points to fill N; indices ascending (index_ops.subsample_points_range)"),
            "fov_crop": {"image": "depth > 0 and P2 projection inside [0,W)x[0,H) (W,H of image_2, else image_size)",
                         "image_size": list(p.image_size), "area_x": list(p.area_x),
                         "area_y": list(p.area_y), "area_z": list(p.area_z)},
        } | ({"keep_beyond": p.keep_beyond} if p.keep_beyond is not None else {}),
        "index_ops": {
            "reference": "models/src/cumodels/index_ops.py; test vectors models/testdata/index_ops.json",
            "rpn_sa": [{"npoint": sa.npoint, "radius": list(sa.radius), "nsample": list(sa.nsample)} for sa in cfg.rpn.sa],
            "rpn_fp": "fp{k}: three_nn(level k points, level k+1 points), level 0 = input points, level l+1 = sa{l} centres",
            "roi_pool": {"extra_width": r.pool_extra_width, "num_points": r.num_points,
                         "empty": "all indices 0; the ROI is dropped before the RCNN"},
            "rcnn_sa": [{"npoint": sa.npoint, "radius": sa.radius, "nsample": sa.nsample} for sa in r.sa],
            "rcnn_sa_coords": "the pooled points' camera-frame coordinates, per ROI; indices local to the ROI",
        },
        "rpn": {
            "bins": {"loc_scope": cfg.rpn.loc_scope, "loc_bin_size": cfg.rpn.loc_bin_size,
                     "num_head_bin": cfg.rpn.num_head_bin, "layout": lay,
                     "decode": "losses.decode_rpn: x,z = point + bin*size + size/2 - scope + res*size; centre y = point y + y_res; ry = bin*2pi/nh + res*pi/nh; hwl = mean*(1+res); location y = centre y + h/2"},
            "nms_test": to_json(cfg.rpn.nms_test),
            "score": "sigmoid(rpn_cls)",
        },
        "rcnn": {
            "decode": "network.decode_residual (boxes output is already decoded)",
            "score_thresh": r.score_thresh, "nms_thresh": r.nms_thresh,
            "log_scales": log_scales,
            "log_scales_layout": "corners24: s = ln b; index 3*k + j: corner k (corner_order), component j = x, y, z (camera rect); box7: first 7 = log scales of the x y z h w l ry residuals; untrained: the scale head was not trained (no uncertainty)",
        },
        "nms": {"rpn": to_json(cfg.rpn.nms_test), "final_bev_iou": r.nms_thresh, "final_max_boxes": r.final_max_boxes},
        "corner_order": {"signs_x_top_z": [list(s) for s in geometry.CORNER_SIGNS],
                         "doc": "crates/cu-core/src/box3.rs: local (x*l/2, -top*h, z*w/2), camera = R(ry) local + location"},
        "tensors": graphs["tensors"],
        "onnx": graphs["onnx"],
        "loss": meta.get("loss"),
        "training": portable_meta({k: v for k, v in meta.items() if k not in ("loss", "metrics")}),
        "metrics": meta.get("metrics", {}),
        "parity_max_abs_diff": graphs["parity_max_abs_diff"],
        "sha256": graphs["sha256"],
    }
    _write_model(out, model)
    return model


def _write_model(out: Path, model: dict) -> None:
    tmp = out / "model.json.tmp"
    tmp.write_text(json.dumps(model, indent=2) + "\n")
    tmp.replace(out / "model.json")


def trained_models(cfg: NetConfig, weights: Path):
    """The RPN and RCNN of ``cfg`` with the weights ``weights/{rpn,rcnn}.pt`` (a run's directory
    or a bundle's ``torch/``)."""
    rpn, rcnn = build_models(cfg)
    rpn.load_state_dict(torch.load(weights / "rpn.pt", map_location="cpu", weights_only=True))
    rcnn.load_state_dict(torch.load(weights / "rcnn.pt", map_location="cpu", weights_only=True))
    return rpn, rcnn


GRAPH_KEYS = ("tensors", "onnx", "parity_max_abs_diff", "sha256")


def rebuild(bundle: Path, fused: bool = True, seed: int = 0) -> dict:
    """Exports a bundle's graphs again from its PyTorch weights (``bundle/torch/{rpn,rcnn}.pt``)
    with today's exporter, in place: model.json keeps every key but the graph-dependent ones
    (``GRAPH_KEYS``), so its config, training record and calibration maps stay. The graphs
    compute the same function (``parity_max_abs_diff`` says how closely), so maps fitted on the
    old graphs' outputs still apply."""
    bundle = Path(bundle)
    missing = [f"torch/{n}" for n in ("rpn.pt", "rcnn.pt") if not (bundle / "torch" / n).is_file()]
    if missing or not (bundle / "model.json").is_file():
        raise FileNotFoundError(f"{bundle}: --rebuild needs model.json and the PyTorch weights torch/rpn.pt and "
                                f"torch/rcnn.pt; missing: {', '.join(missing) or 'model.json'}")
    old = json.loads((bundle / "model.json").read_text())
    cfg = load_config(old["config"], str(bundle / "model.json"))
    rpn, rcnn = trained_models(cfg, bundle / "torch")
    with tempfile.TemporaryDirectory(dir=bundle) as d:
        graphs = export_graphs(cfg, rpn, rcnn, Path(d), seed, fused)
        model = {k: graphs[k] if k in GRAPH_KEYS else v for k, v in old.items()}
        for name in ("rpn.onnx", "rcnn.onnx"):
            (Path(d) / name).replace(bundle / name)
    _write_model(bundle, model)
    return model


def migrate(model: dict) -> dict:
    """A format-1 ``model.json`` upgraded to the current format, graphs untouched (their sha256
    stay valid): ``config.rcnn.final_max_boxes`` and ``nms.final_max_boxes`` (100, what every
    format-1 bundle's pipeline kept), ``rcnn.log_scales`` from the loss, and portable paths in
    ``training``."""
    if model.get("format_version") == FORMAT_VERSION:
        return model
    if model.get("format_version") != 1:
        raise ValueError(f"cannot migrate format_version {model.get('format_version')!r} (only 1)")
    m = json.loads(json.dumps(model))
    m["format_version"] = FORMAT_VERSION
    m["config"]["rcnn"].setdefault("final_max_boxes", 100)
    m["nms"]["final_max_boxes"] = m["config"]["rcnn"]["final_max_boxes"]
    if m.get("loss") not in LOG_SCALES:
        raise ValueError(f"unknown stage-2 loss {m.get('loss')!r}")
    m["rcnn"]["log_scales"] = LOG_SCALES[m.get("loss")]
    m["rcnn"]["log_scales_layout"] = (
        "corners24: s = ln b; index 3*k + j: corner k (corner_order), component j = x, y, z (camera rect); box7: "
        "first 7 = log scales of the x y z h w l ry residuals; untrained: the scale head was not trained (no uncertainty)")
    m["training"] = portable_meta(m.get("training", {}))
    return m


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m cumodels.export", description=__doc__.split("\n")[0])
    ap.add_argument("run", nargs="?", type=Path, help="run directory (config.json, rpn.pt, rcnn.pt)")
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--random", action="store_true", help="export an untrained model")
    ap.add_argument("--config", default="lite")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--migrate", action="store_true",
                    help="upgrade the model.json of the bundle --out to the current format (graphs untouched)")
    ap.add_argument("--rebuild", action="store_true",
                    help="export the graphs of the bundle --out again from its torch/ weights, keeping the rest of its model.json")
    ap.add_argument("--no-fuse", action="store_true",
                    help="the graphs of the training modules as they are (BatchNorm, grouped first layers), not cumodels.fuse's")
    a = ap.parse_args(argv)
    if a.rebuild:
        torch.set_num_threads(2)
        try:
            m = rebuild(a.out, fused=not a.no_fuse, seed=a.seed)
        except FileNotFoundError as e:
            ap.exit(2, f"python -m cumodels.export: {e}\n")
        for g, d in m["parity_max_abs_diff"].items():
            print(f"ORT vs PyTorch max abs diff, {g}: " + ", ".join(f"{k} {v:.3g}" for k, v in d.items()))
        print(f"rebuilt {a.out}/rpn.onnx, rcnn.onnx; model.json's {', '.join(GRAPH_KEYS)}")
        return
    if a.migrate:
        p = a.out / "model.json"
        m = migrate(json.loads(p.read_text()))
        tmp = p.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(m, indent=2) + "\n")
        tmp.replace(p)
        print(f"{p}: format_version {m['format_version']}")
        return
    torch.set_num_threads(2)
    if a.random:
        cfg = load_config(a.config)
        torch.manual_seed(a.seed)
        rpn, rcnn = build_models(cfg)
        meta = {"loss": None, "data": None, "note": f"randomly initialised, torch.manual_seed({a.seed}); for tests only"}
    else:
        if a.run is None:
            ap.error("give RUN_DIR or --random")
        cfg = load_config(json.loads((a.run / "config.json").read_text()), str(a.run / "config.json"))
        rpn, rcnn = trained_models(cfg, a.run)
        meta = json.loads((a.run / "meta.json").read_text()) if (a.run / "meta.json").exists() else {}
        ev = a.run / "val" / "eval.json"
        if ev.exists():
            meta["metrics"] = json.loads(ev.read_text())
    m = export_bundle(cfg, rpn, rcnn, a.out, meta, a.seed, fused=not a.no_fuse)
    for g, d in m["parity_max_abs_diff"].items():
        print(f"ORT vs PyTorch max abs diff, {g}: " + ", ".join(f"{k} {v:.3g}" for k, v in d.items()))
    print(f"wrote {a.out}/rpn.onnx, rcnn.onnx, model.json")


if __name__ == "__main__":
    main()
