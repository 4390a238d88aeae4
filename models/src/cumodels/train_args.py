"""The command line of ``python -m cumodels.train`` (:func:`parse_args`; the module doc of
:mod:`cumodels.train` describes the run it starts)."""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from . import realaug
from .losses import STAGE2_LOSSES

def _prob_share(text: str) -> tuple[float, float]:
    try:
        p, s = (float(v) for v in text.split(":"))
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{text!r}: expected PROB:SHARE, e.g. 0.5:0.3") from e
    if not (0 <= p <= 1 and 0 <= s <= 1):
        raise argparse.ArgumentTypeError(f"{text!r}: both values must be in [0, 1]")
    return p, s


def loss_list(text: str) -> list[str]:
    out = [t.strip() for t in text.split(",") if t.strip()]
    bad = [t for t in out if t not in STAGE2_LOSSES]
    if bad or not out or len(set(out)) != len(out):
        raise argparse.ArgumentTypeError(f"{text!r}: expected distinct losses among {', '.join(STAGE2_LOSSES)}")
    return out


def parse_args(argv=None):
    ap = argparse.ArgumentParser(prog="python -m cumodels.train", description="Trains the RPN and / or the RCNN of a cu bundle (see cumodels.train)")
    ap.add_argument("--data", required=True, help="KITTI-layout root")
    ap.add_argument("--config", default="lite", help="config name (models/configs) or .json path")
    ap.add_argument("--loss", default="corner-laplace", type=loss_list,
                    help=f"stage-2 loss ({', '.join(STAGE2_LOSSES)}), or several, comma-separated: "
                    "they are trained side by side on the same batches and ROIs, each in OUT/<loss>/")
    ap.add_argument("--out", required=True, type=Path, help="run directory")
    ap.add_argument("--stage", default="both", choices=["rpn", "rcnn", "both", "val"])
    ap.add_argument("--rpn", help="RPN run dir or rpn.pt for --stage rcnn / val (default: OUT/rpn.pt)")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--save-epochs", action="store_true",
                    help="also keep the weights after each epoch as OUT/<loss>/epochs/<stage>-e<N>.pt")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--epochs", type=int, help="override the config's epochs")
    ap.add_argument("--batch-size", type=int)
    ap.add_argument("--lr", type=float)
    ap.add_argument("--max-frames", type=int, help="train on the first N frames of the split only")
    ap.add_argument("--max-val", type=int, help="validate on the first N frames only")
    ap.add_argument("--train-split", default="train")
    ap.add_argument("--data-repeat", type=int, default=1, help="--data's frames appear N times per epoch")
    ap.add_argument("--mix", action="append", default=[], metavar="ROOT:SPLIT:REPEAT",
                    help="another KITTI set in the training epochs (repeatable), e.g. the real train frames")
    ap.add_argument("--init", help="start from the weights in DIR (rpn.pt for the RPN stage, rcnn.pt for the RCNN)")
    ap.add_argument("--gt-db", metavar="ROOT:SPLIT", help="GT-box sampling from the Car boxes of these (real) frames")
    ap.add_argument("--gt-target", type=int, default=0, help="paste database boxes until a frame has N cars")
    ap.add_argument("--object-dropout", type=float, default=0.0, help="drop up to this share of each GT box's points")
    ap.add_argument("--beam-dropout", type=_prob_share, default=(0.0, 0.0), metavar="PROB:SHARE",
                    help="with probability PROB drop up to SHARE of the 64 laser rings")
    ap.add_argument("--point-dropout", type=float, default=0.0, help="drop up to this share of all points")
    ap.add_argument("--aug-sets", default="all", metavar="all|mix|K,...",
                    help="which sets get the GT sampling and dropouts: all (default), mix (the --mix sets "
                    "only), or set numbers (0 = --data, 1.. = each --mix in order)")
    ap.add_argument("--val-split", default="val")
    ap.add_argument("--no-val", action="store_true")
    ap.add_argument("--no-eval", action="store_true", help="write the val results without evaluating them (cu_kitti)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--log-every", type=int, default=10)
    ap.add_argument("--ckpt-every", type=int, default=200, help="also checkpoint every N steps mid-epoch (0: epoch ends only)")
    ap.add_argument("--ckpt-minutes", type=float, default=10.0,
                    help="and at least every M minutes of training (0: by steps and epoch ends only)")
    ap.add_argument("--stop-after", type=int, metavar="STEPS",
                    help="stop the stage once it has taken STEPS steps (counted from its start, resumed "
                    "steps included), its checkpoint written; --resume continues it")
    ap.add_argument("--allow-init-config-diff", action="store_true",
                    help="load --init's weights even when the config they were trained with (their run's "
                    "config.json or bundle's model.json) has another network than --config")
    ap.add_argument("--workers", type=int, default=1, help="DataLoader workers computing frames + index ops (0: in process)")
    ap.add_argument("--fast", action="store_true",
                    help="fast_train.py's training steps (the same computation up to float rounding; one process)")
    ap.add_argument("--rcnn-cache", metavar="DIR",
                    help="stage 2 from stage-1 outputs cached in DIR per RPN, frame and view (rcnn_cache.py)")
    ap.add_argument("--rcnn-cache-views", type=int, default=2, metavar="V",
                    help="augmented views cached per frame; epoch e uses view e %% V (default 2)")
    ap.add_argument("--bn-stats", action="store_true",
                    help="re-estimate the stage's BatchNorm running statistics on --data only: forward passes in "
                    "training mode without gradients, the statistics averaged over every batch of the epochs "
                    "(momentum None, from reset ones); the weights stay --init's")
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = ap.parse_args(argv)
    if args.bn_stats and not args.init:
        ap.error("--bn-stats re-estimates the statistics of --init's weights: give --init")
    if args.lr is not None and not args.lr >= 0:
        ap.error(f"--lr {args.lr}: must be >= 0")
    if args.stop_after is not None and args.stop_after < 1:
        ap.error(f"--stop-after {args.stop_after}: must be >= 1")
    try:  # the sets of --aug-sets, parsed once (None: every frame)
        args.aug_set_ids = realaug.parse_aug_sets(args.aug_sets, 1 + len(args.mix))
    except ValueError as e:
        ap.error(str(e))
    return args
