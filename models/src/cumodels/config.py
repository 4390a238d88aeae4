"""Network configurations live in files (models/configs/*.json), never in code.

``load_config("lite")`` reads the packaged ``configs/lite.json`` next to this repository's
``models/`` folder, or any path to a JSON file, into a :class:`NetConfig`: frozen dataclasses
whose every key and type is checked (:mod:`cumodels.schema`), so a misspelt or mistyped key is a
:class:`ConfigError` naming the file and the key. A file with ``"base": NAME`` is that config with
the file's other keys merged over it, key by key (``configs/lite8k.json``: ``lite`` with another
point budget); each file's own keys are checked against the schema, the merged whole must be
complete. The readers use attributes (``cfg.rpn.sa[0].npoint``); :meth:`NetConfig.to_dict` gives
the JSON object that run directories (``config.json``) and bundles (``model.json``) record, with
the source's key order, so that a config read and written again is the same bytes.
"""

from __future__ import annotations

import copy
import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .schema import OMIT_DEFAULT, SchemaError, join, parse, to_json

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"


class ConfigError(SchemaError):
    """A config that does not fit the schema or breaks one of its rules (names file and key)."""


# ----------------------------------------------------------------------------- the schema


@dataclass(frozen=True)
class Points:
    """The point budget and the field of view (camera rect coordinates)."""

    num_points: int
    use_intensity: bool
    area_x: tuple[float, float]
    area_y: tuple[float, float]
    area_z: tuple[float, float]
    image_size: tuple[int, int]  # W, H: the FOV crop when a frame has no image_2
    # range-aware budget: every FOV point at rect z >= keep_beyond is kept (index_ops.subsample_points_range)
    keep_beyond: float | None = field(default=None, metadata=OMIT_DEFAULT)


@dataclass(frozen=True)
class RpnSA:
    """One RPN set-abstraction level (multi-scale grouping: one radius, nsample, MLP per scale)."""

    npoint: int
    radius: tuple[float, ...]
    nsample: tuple[int, ...]
    mlps: tuple[tuple[int, ...], ...]


@dataclass(frozen=True)
class Nms:
    """Proposal NMS: the top ``pre`` scores, BEV IoU ``thresh``, at most ``post`` kept."""

    pre: int
    post: int
    thresh: float


@dataclass(frozen=True)
class Rpn:
    """Stage 1: the point-wise backbone, its heads, bins, focal loss and proposals."""

    sa: tuple[RpnSA, ...]
    fp: tuple[tuple[int, ...], ...]
    cls_fc: tuple[int, ...]
    reg_fc: tuple[int, ...]
    dropout: float
    loc_scope: float
    loc_bin_size: float
    num_head_bin: int
    focal_alpha: float
    focal_gamma: float
    fg_extra_width: float
    nms_train: Nms
    nms_test: Nms


@dataclass(frozen=True)
class RcnnSA:
    """One RCNN set-abstraction layer; ``npoint`` -1 is the global one (no radius, nsample)."""

    npoint: int
    radius: float | None
    nsample: int | None
    mlp: tuple[int, ...]


@dataclass(frozen=True)
class GtJitter:
    """Jittered copies of the GT boxes among the training ROIs (normal sigmas)."""

    copies: int
    xyz: float
    hwl: float
    ry: float


@dataclass(frozen=True)
class Rcnn:
    """Stage 2: ROI pooling, the refinement network, ROI sampling and the final boxes."""

    pool_extra_width: float
    num_points: int
    xyz_up: tuple[int, ...]
    sa: tuple[RcnnSA, ...]
    cls_fc: tuple[int, ...]
    reg_fc: tuple[int, ...]
    scale_fc: tuple[int, ...]
    dropout: float
    range_norm: float
    roi_per_image: int
    fg_ratio: float
    reg_fg_thresh: float
    cls_fg_thresh: float
    cls_bg_thresh: float
    gt_jitter: GtJitter
    score_thresh: float
    nms_thresh: float
    log_scale_clamp: float
    final_max_boxes: int = 100  # configs written before the key all used 100
    # the box regression also sees the ROI's log size (network.RCNN)
    reg_roi_size: bool = field(default=False, metadata=OMIT_DEFAULT)


@dataclass(frozen=True)
class StageTrain:
    """A stage's default schedule (``cumodels.train`` flags override it)."""

    epochs: int
    batch_size: int
    lr: float
    weight_decay: float


@dataclass(frozen=True)
class Aug:
    """The geometric augmentation of every training frame (``data.augment``)."""

    flip: bool
    rot_range_deg: float
    scale: tuple[float, float]


@dataclass(frozen=True)
class Train:
    rpn: StageTrain
    rcnn: StageTrain
    aug: Aug


@dataclass(frozen=True)
class NetConfig:
    """A whole network configuration (one ``configs/*.json`` with its base chain resolved)."""

    name: str
    description: str
    classes: tuple[str, ...]
    mean_size_hwl: tuple[tuple[float, float, float], ...]
    points: Points
    rpn: Rpn
    rcnn: Rcnn
    train: Train

    def to_dict(self) -> dict:
        """The JSON object of this config (a fresh ``dict``; the source file's key order)."""
        return to_json(self)


# ----------------------------------------------------------------------------- loading


def config_path(name_or_path: str | Path) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".json" and p.exists():
        return p
    cand = CONFIG_DIR / f"{name_or_path}.json"
    if cand.exists():
        return cand
    known = sorted(q.stem for q in CONFIG_DIR.glob("*.json"))
    raise FileNotFoundError(f"no config {name_or_path!r}: give a .json path or one of {known}")


def load_config(source: str | Path | dict | NetConfig, where: str | None = None) -> NetConfig:
    """The config of a name (``models/configs/NAME.json``), a ``.json`` path, or a JSON object
    (``where`` names it in errors, e.g. the run directory's ``config.json``)."""
    if isinstance(source, NetConfig):
        return source
    if isinstance(source, dict):
        return from_dict(source, where or "config")
    path = config_path(source)
    raw, chain = _read(path, ())
    label = str(path) if len(chain) == 1 else f"{path} (base {' <- '.join(p.name for p in chain[1:])})"
    return from_dict(raw, where or label)


def from_dict(raw: dict, where: str) -> NetConfig:
    """A whole config from its JSON object: the schema, then :func:`validate`."""
    cfg = parse(NetConfig, raw, f"{where}: ", ConfigError)
    validate(cfg, where)
    return cfg


def _read(path: Path, seen: tuple) -> tuple[dict, tuple[Path, ...]]:
    """One config file with its ``base`` chain resolved (each file's own keys checked), and the
    chain of files (this one first)."""
    if path.resolve() in seen:
        raise ConfigError(f"{path}: its 'base' chain comes back to itself")
    try:
        with open(path) as f:
            cfg = json.load(f)
    except json.JSONDecodeError as e:
        raise ConfigError(f"{path}: not JSON ({e})") from None
    if not isinstance(cfg, dict):
        raise ConfigError(f"{path}: expected a JSON object")
    base = cfg.pop("base", None)
    parse(NetConfig, cfg, f"{path}: ", ConfigError, partial=base is not None)
    if base is None:
        return cfg, (path,)
    if not isinstance(base, str):
        raise ConfigError(f"{path}: base: expected the name or path of a config, got {json.dumps(base)}")
    try:
        base_path = config_path(base)
    except FileNotFoundError as e:
        raise ConfigError(f"{path}: base: {e}") from None
    under, chain = _read(base_path, (*seen, path.resolve()))
    return _merge(under, cfg), (path, *chain)


def _merge(base: dict, over: dict) -> dict:
    """``over``'s keys over ``base``'s; nested objects merge, anything else is replaced."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else copy.deepcopy(v)
    return out


def validate(cfg: NetConfig, where: str = "config") -> None:
    """The rules across keys (:class:`ConfigError` naming ``where`` and the key)."""

    def bad(key: str, why: str) -> ConfigError:
        return ConfigError(f"{join(where + ': ', key)}: {why}")

    rpn, rcnn = cfg.rpn, cfg.rcnn
    if len(rpn.fp) != len(rpn.sa):
        raise bad("rpn.fp", f"needs one entry per SA level ({len(rpn.sa)}), has {len(rpn.fp)}")
    n = cfg.points.num_points
    for i, sa in enumerate(rpn.sa):
        if not (len(sa.radius) == len(sa.nsample) == len(sa.mlps)):
            raise bad(f"rpn.sa[{i}]", "needs as many radius, nsample and mlps entries")
        if sa.npoint > n:
            raise bad(f"rpn.sa[{i}].npoint", f"{sa.npoint} > the level before's {n}: must not grow")
        n = sa.npoint
    if n < 3:
        raise bad(f"rpn.sa[{len(rpn.sa) - 1}].npoint", "the last level needs >= 3 points (three-NN)")
    if not rcnn.sa or rcnn.sa[-1].npoint != -1:
        raise bad("rcnn.sa", "the last layer must be global (npoint -1)")
    for i, sa in enumerate(rcnn.sa[:-1]):
        if sa.npoint < 1 or sa.radius is None or sa.nsample is None:
            raise bad(f"rcnn.sa[{i}]", "a non-global layer needs npoint >= 1, a radius and an nsample")
    if not cfg.classes or len(cfg.mean_size_hwl) < 1:
        raise bad("classes", "name at least one class, with its mean_size_hwl")


def reg_channels(cfg: NetConfig) -> int:
    """Channels of the RPN's bin-based box output."""
    r = cfg.rpn
    per_loc = int(round(r.loc_scope / r.loc_bin_size)) * 2
    return per_loc * 4 + 1 + r.num_head_bin * 2 + 3


def replace(cfg: NetConfig, changes: dict[str, Any]) -> NetConfig:
    """``cfg`` with dotted keys changed (``{"points.num_points": 512, "rpn.sa.0.npoint": 128}``:
    a number indexes a list), checked like a file."""
    d = cfg.to_dict()
    for key, value in changes.items():
        *path, last = key.split(".")
        node: Any = d
        for p in path:
            node = node[int(p)] if isinstance(node, list) else node[p]
        if isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value
    return from_dict(d, f"{cfg.name} with {', '.join(changes)}")


# ----------------------------------------------------------------------------- named constants

# `cu synth --val-fraction` of the synthetic KITTI stand-in: the split takes frame i into val when
# floor((i + 1) f) > floor(i f), so over 7481 frames this f gives exactly the 3DOP sizes,
# 3712 train / 3769 val (models/README.md, "Train"). Dataset files say "3dop" for it.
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

# The keys the RPN's weights depend on (``--rpn``'s check; the RCNN keys are the run's own).
RPN_KEYS = ("classes", "mean_size_hwl", "points", "rpn")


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


def init_config(src: str | Path) -> tuple[NetConfig, Path] | None:
    """The config that the weights at ``src`` were trained with, and the file it was read from:
    a run directory's ``config.json``, or the ``model.json`` of the bundle whose ``torch/`` holds
    them (``src`` may be that ``torch/`` directory, a weights file in it, or the bundle). None
    when no such file is found."""
    p = Path(src)
    d = p.parent if p.suffix == ".pt" else p
    for cand in (d / "config.json", d / "model.json", d.parent / "model.json"):
        if cand.is_file():
            data = json.loads(cand.read_text())
            raw = data.get("config") if cand.name == "model.json" else data
            if isinstance(raw, dict) and "rpn" in raw and "rcnn" in raw:
                return from_dict(raw, f"{cand}" + (" config" if cand.name == "model.json" else "")), cand
    return None


def _free(key: str) -> bool:
    return any(key == k or key.startswith(k + ".") for k in INIT_FREE_KEYS)


def _full(cfg: NetConfig) -> dict:
    """Every field, defaults included (tuples as lists): what two configs are compared on."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def network_diff(run_cfg: NetConfig, init_cfg: NetConfig, only: tuple[str, ...] | None = None) -> list[tuple]:
    """``(key, run's value, init's value)`` of the network keys where weights trained with
    ``init_cfg`` do not fit ``run_cfg`` (``only``: these top-level keys)."""
    bad = []
    for key, mine, theirs in config_diff(_full(run_cfg), _full(init_cfg)):
        if _free(key) or (only is not None and key.split(".")[0] not in only):
            continue
        if key == "rcnn.reg_roi_size" and mine and not theirs:
            continue  # the upgrade load_rcnn_init does
        if key in ("rpn.sa", "rcnn.sa") and _sampling_only(mine, theirs):
            continue
        bad.append((key, mine, theirs))
    return bad


# Per set-abstraction level, the keys that only choose which points are grouped: how many
# centres and how many neighbours each pools over (a max over neighbours, so no weight's shape
# depends on either). A level's radius (the scale its offsets are read at) and its MLP are not.
SA_SAMPLING_KEYS = frozenset({"npoint", "nsample"})


def _sampling_only(mine: list, theirs: list) -> bool:
    """Whether two ``sa`` lists (every field, :func:`_full`) differ only in
    :data:`SA_SAMPLING_KEYS` (``validate`` keeps the RCNN's last level global in both)."""

    def fixed(levels: list) -> list:
        return [{k: v for k, v in lv.items() if k not in SA_SAMPLING_KEYS} for lv in levels]

    return fixed(mine) == fixed(theirs)


def describe_diff(bad: list[tuple]) -> str:
    diffs = "; ".join(f"{k}: {json.dumps(m)} here, {json.dumps(t)} in the init" for k, m, t in bad[:6])
    return diffs + (f" (and {len(bad) - 6} more)" if len(bad) > 6 else "")


def check_init_config(run_cfg: NetConfig, src: str | Path, flag: str = "--init",
                      only: tuple[str, ...] | None = None) -> Path | None:
    """Refuses weights from ``src`` trained with a config whose network differs from
    ``run_cfg``'s (:class:`InitConfigError` naming both configs and the keys; both stages' keys
    are compared, as the RCNN reads the RPN's features; ``only``: these top-level keys, e.g.
    :data:`RPN_KEYS` for a frozen RPN). Returns the file the init's config was read from (None:
    none found, nothing to compare)."""
    found = init_config(src)
    if found is None:
        return None
    init_cfg, where = found
    bad = network_diff(run_cfg, init_cfg, only)
    if bad:
        raise InitConfigError(
            f"{flag} {src}: its weights were trained with config {init_cfg.name!r} ({where}), but this run's "
            f"config is {run_cfg.name!r}, whose network differs: {describe_diff(bad)}. Train with --config "
            f"{init_cfg.name} (or a config whose network is the same), or start without {flag}."
        )
    return where
