"""Time of the PyTorch eager pipeline (``cumodels.train.detect``: reference numpy index ops +
torch modules) per frame, with the weights of a bundle (default models/lite8k-roof5, the embedded default, from models/lite8k-roof5/torch/), on N threads.
Prints one JSON line; ``cargo run --release -p cu-infer --example bench`` runs it to compare.

    .venv/bin/python models/scripts/bench_torch.py --kitti ../shared/kitti-sample --split val
"""

import argparse
import json
import time
from pathlib import Path

import torch

from cumodels.config import load_config
from cumodels.data import KittiDataset
from cumodels.train import build_models, detect, rpn_forward, rpn_sample

REPO = Path(__file__).resolve().parents[2]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--kitti", type=Path, required=True)
    ap.add_argument("--split", default="val")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=1)
    ap.add_argument("--model", type=Path, default=REPO / "models" / "lite8k-roof5",
                    help="bundle dir: weights from DIR/torch/{rpn,rcnn}.pt; crates/cu-infer/tests/data/random-lite: seed-0 random")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    model = json.loads((a.model / "model.json").read_text())
    cfg = load_config(model["config"])
    torch.manual_seed(0)
    rpn, rcnn = build_models(cfg)
    if (a.model / "torch" / "rpn.pt").exists():
        rpn.load_state_dict(torch.load(a.model / "torch" / "rpn.pt", map_location="cpu", weights_only=True))
        rcnn.load_state_dict(torch.load(a.model / "torch" / "rcnn.pt", map_location="cpu", weights_only=True))
    elif a.model.name != "random-lite":
        raise SystemExit(f"{a.model}: no torch/rpn.pt and torch/rcnn.pt to load")
    rpn.eval()
    rcnn.eval()
    ds = KittiDataset(a.kitti, a.split, cfg, require_labels=False)
    detect(cfg, rpn, rcnn, ds.load(0))  # warm-up
    n, total, index_s, boxes = 0, 0.0, 0.0, 0
    for _ in range(a.reps):
        for i in range(len(ds)):
            t0 = time.perf_counter()
            f = ds.load(i)
            b, _, _ = detect(cfg, rpn, rcnn, f)
            total += time.perf_counter() - t0
            t1 = time.perf_counter()
            rpn_sample(cfg, f, None)
            index_s += time.perf_counter() - t1
            boxes += len(b)
            n += 1
    print(json.dumps({"frames": n, "ms_per_frame": 1e3 * total / n, "rpn_index_ms_per_frame": 1e3 * index_s / n,
                      "boxes": boxes, "threads": a.threads, "torch": torch.__version__}))


if __name__ == "__main__":
    main()
