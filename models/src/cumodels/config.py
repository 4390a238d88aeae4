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
