"""The tiny `lite` configuration the training tests run (small point and ROI budgets)."""

from cumodels.config import NetConfig, load_config, replace


def tiny_cfg(rcnn_dropout: float = 0.0) -> NetConfig:
    changes = {"points.num_points": 512, "rcnn.roi_per_image": 8, "rcnn.num_points": 32,
               "rcnn.dropout": rcnn_dropout}  # lite's RPN has dropout 0.5 already
    changes.update({f"rpn.sa.{i}.npoint": n for i, n in enumerate((128, 32, 16, 8))})
    return replace(load_config("lite"), changes)
