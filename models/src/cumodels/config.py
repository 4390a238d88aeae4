"""Network configurations live in files (models/configs/*.json), never in code.

``load_config("lite")`` reads the packaged ``configs/lite.json`` next to this repository's
``models/`` folder, or any path to a JSON file. A file with ``"base": NAME`` is that config with
the file's other keys merged over it, key by key (``configs/lite8k.json``: ``lite`` with another
point budget); the result is a whole config, as run directories and bundles record it.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"


def config_path(name_or_path: str | Path) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".json" and p.exists():
        return p
    cand = CONFIG_DIR / f"{name_or_path}.json"
    if cand.exists():
        return cand
    known = sorted(q.stem for q in CONFIG_DIR.glob("*.json"))
    raise FileNotFoundError(f"no config {name_or_path!r}: give a .json path or one of {known}")


def load_config(name_or_path: str | Path | dict) -> dict:
    """The config as a plain dict (a deep copy when a dict is given)."""
    if isinstance(name_or_path, dict):
        return upgrade(copy.deepcopy(name_or_path))
    cfg = _read(config_path(name_or_path), ())
    validate(cfg)
    return upgrade(cfg)


def _read(path: Path, seen: tuple) -> dict:
    """One config file with its ``base`` chain resolved."""
    if path.resolve() in seen:
        raise ValueError(f"{path}: its 'base' chain comes back to itself")
    with open(path) as f:
        cfg = json.load(f)
    base = cfg.pop("base", None)
    if base is None:
        return cfg
    return _merge(_read(config_path(base), (*seen, path.resolve())), cfg)


def _merge(base: dict, over: dict) -> dict:
    """``over``'s keys over ``base``'s; nested objects merge, anything else is replaced."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else copy.deepcopy(v)
    return out


def upgrade(cfg: dict) -> dict:
    """Fills keys that configs written before them lack (run directories, bundles of format
    1), with the value every such config used: ``rcnn.final_max_boxes`` 100."""
    cfg["rcnn"].setdefault("final_max_boxes", 100)
    return cfg


def validate(cfg: dict) -> None:
    rpn, rcnn = cfg["rpn"], cfg["rcnn"]
    if len(rpn["fp"]) != len(rpn["sa"]):
        raise ValueError("rpn.fp needs one entry per SA level")
    n = cfg["points"]["num_points"]
    for sa in rpn["sa"]:
        if not (len(sa["radius"]) == len(sa["nsample"]) == len(sa["mlps"])):
            raise ValueError("each rpn SA level needs as many radii, nsample and mlps")
        if sa["npoint"] > n:
            raise ValueError("rpn SA npoint must not grow")
        n = sa["npoint"]
    if n < 3:
        raise ValueError("the last rpn SA level needs >= 3 points (three-NN)")
    if not isinstance(rcnn.get("reg_roi_size", False), bool):
        raise ValueError("rcnn.reg_roi_size must be true or false")
    if rcnn["sa"][-1]["npoint"] != -1:
        raise ValueError("the last rcnn SA layer must be global (npoint -1)")


def reg_channels(cfg: dict) -> int:
    """Channels of the RPN's bin-based box output."""
    r = cfg["rpn"]
    per_loc = int(round(r["loc_scope"] / r["loc_bin_size"])) * 2
    return per_loc * 4 + 1 + r["num_head_bin"] * 2 + 3


# ----------------------------------------------------------------------------- named constants

# `cu synth --val-fraction` of the synthetic KITTI stand-in: the split takes frame i into val when
# floor((i + 1) f) > floor(i f), so over 7481 frames this f gives exactly the 3DOP sizes,
# 3712 train / 3769 val (models/README.md, "Train").
SYNTH_VAL_FRACTION_3DOP = 0.50387


# ----------------------------------------------------------------------------- --init's config

# The config keys that may differ between a run and the weights it starts from (``--init``):
# what the point budget, the training, the sampling and the post-processing read, never the
# weights' shapes or what a weight means. ``rcnn.reg_roi_size`` may go from false to true only
# (``network.load_rcnn_init`` gives the new inputs zero weights).
INIT_FREE_KEYS = frozenset({
    "name", "description", "train", "points.num_points", "points.keep_beyond",
    "rpn.dropout", "rpn.focal_alpha", "rpn.focal_gamma", "rpn.fg_extra_width", "rpn.nms_train", "rpn.nms_test",
    "rcnn.dropout", "rcnn.roi_per_image", "rcnn.fg_ratio", "rcnn.reg_fg_thresh", "rcnn.cls_fg_thresh",
    "rcnn.cls_bg_thresh", "rcnn.gt_jitter", "rcnn.score_thresh", "rcnn.nms_thresh", "rcnn.final_max_boxes",
    "rcnn.log_scale_clamp",
})


class InitConfigError(ValueError):
    """``--init DIR``'s weights were trained with a config whose network differs from the run's."""


def config_diff(a: dict, b: dict, prefix: str = "") -> list[tuple[str, object, object]]:
    """``(dotted key, value in a, value in b)`` of every leaf where ``a`` and ``b`` differ
    (a key missing on one side reads as ``None``)."""
    out: list[tuple[str, object, object]] = []
    for k in sorted(set(a) | set(b)):
        va, vb, key = a.get(k), b.get(k), f"{prefix}{k}"
        if isinstance(va, dict) and isinstance(vb, dict):
            out += config_diff(va, vb, key + ".")
        elif va != vb:
            out.append((key, va, vb))
    return out


def init_config(src: str | Path) -> tuple[dict, Path] | None:
    """The config that the weights at ``src`` were trained with, and the file it was read from:
    a run directory's ``config.json``, or the ``model.json`` of the bundle whose ``torch/`` holds
    them (``src`` may be that ``torch/`` directory, a weights file in it, or the bundle). None
    when no such file is found."""
    p = Path(src)
    d = p.parent if p.suffix == ".pt" else p
    for cand in (d / "config.json", d / "model.json", d.parent / "model.json"):
        if cand.is_file():
            data = json.loads(cand.read_text())
            cfg = data.get("config") if cand.name == "model.json" else data
            if isinstance(cfg, dict) and "rpn" in cfg and "rcnn" in cfg:
                return upgrade(copy.deepcopy(cfg)), cand
    return None


def _free(key: str) -> bool:
    return any(key == k or key.startswith(k + ".") for k in INIT_FREE_KEYS)


def check_init_config(run_cfg: dict, src: str | Path) -> Path | None:
    """Refuses weights from ``src`` trained with a config whose network differs from
    ``run_cfg``'s (:class:`InitConfigError` naming both configs and the keys; both stages' keys
    are compared, as the RCNN reads the RPN's features). Returns the file the init's config was
    read from (None: none found, nothing to compare)."""
    found = init_config(src)
    if found is None:
        return None
    init_cfg, where = found
    a, b = copy.deepcopy(run_cfg), copy.deepcopy(init_cfg)
    for c in (a, b):  # configs of before the key read it as false
        c["rcnn"].setdefault("reg_roi_size", False)
    bad = []
    for key, mine, theirs in config_diff(a, b):
        if _free(key):
            continue
        if key == "rcnn.reg_roi_size" and mine and not theirs:
            continue  # the upgrade load_rcnn_init does
        bad.append((key, mine, theirs))
    if bad:
        diffs = "; ".join(f"{k}: {json.dumps(m)} here, {json.dumps(t)} in the init" for k, m, t in bad[:6])
        more = f" (and {len(bad) - 6} more)" if len(bad) > 6 else ""
        raise InitConfigError(
            f"--init {src}: its weights were trained with config {init_cfg.get('name')!r} ({where}), but this run's "
            f"config is {run_cfg.get('name')!r}, whose network differs: {diffs}{more}. Train with --config "
            f"{init_cfg.get('name')} (or a config whose network is the same), or start without --init."
        )
    return where
