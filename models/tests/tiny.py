"""The tiny `lite` configuration the training tests run (small point and ROI budgets)."""

from cumodels.config import load_config


def tiny_cfg(rcnn_dropout: float = 0.0) -> dict:
    cfg = load_config("lite")
    cfg["points"]["num_points"] = 512
    for sa, n in zip(cfg["rpn"]["sa"], (128, 32, 16, 8)):
        sa["npoint"] = n
    cfg["rcnn"]["roi_per_image"] = 8
    cfg["rcnn"]["num_points"] = 32
    cfg["rcnn"]["dropout"] = rcnn_dropout  # lite's RPN has dropout 0.5 already
    return cfg
