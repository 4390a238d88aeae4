"""Experiments as data: ``python -m cumodels.experiment run|status|list|check [NAME]``, ``table [--write FILE]``.

An experiment is a file ``models/experiments/NAME.json`` (or ``.toml``) of the keys of
:class:`Experiment` (unknown keys are refused, with the known ones named)::

    {"description": "...", "init": "models/lite8k-long", "config": "lite8k", "loss": "corner-laplace",
     "seed": 25,
     "data": [{"root": "../shared/kitti-real-train", "split": "train", "repeat": 10}],
     "stages": [{"stage": "rcnn", "epochs": 3, "lr": 2e-4}],
     "aug": {"gt_db": null, "gt_target": 0, "object_dropout": 0.0, "beam_dropout": [0, 0], "point_dropout": 0.0},
     "cv": {"folds": 4, "by": "drive", "root": "../shared/kitti-real-train", "bootstrap": 1000},
     "train": {"threads": 1, "workers": 1, "ckpt_every": 100, "ckpt_minutes": 10}}

Relative paths are relative to the repository root. ``init`` is a bundle (``model.json``,
``rpn.onnx``, ``rcnn.onnx``, ``torch/{rpn,rcnn}.pt``): the stages start from its weights, and an
experiment without stages detects with the bundle itself (a baseline). ``stages`` run in order,
each ``python -m cumodels.train`` (``rpn`` or ``rcnn``; each stage starts from the last weights of
its network, the RCNN on the last RPN, frozen). ``aug``: the real-scan augmentation flags of
``models/scripts/realaug.sh`` (``cumodels.realaug``).

``cv``: the frames of ``cv.root``'s split are put in ``folds`` folds by drive (the
``cv.groups`` file, default ``ROOT/drives.tsv``: ``<id> TAB <drive>``; :func:`assign_folds`); for
each fold the stages train on the other folds' frames (the ``data`` entry whose root is
``cv.root`` gets the fold's training split, and so does an ``aug.gt_db`` of that root), the result
is exported (``cumodels.export``) and ``cu detect`` writes its detections of the held-out frames
into one pooled out-of-fold directory, which ``cu eval --pred`` evaluates over all the frames at
the end (with ``--bootstrap N --groups FILE`` where ``cu eval`` has them; ``cv.compare``: another
experiment's pooled detections against these, the paired bootstrap of ``cu eval --compare``). Without ``cv`` an
``eval`` entry (``root``, ``split``) detects and evaluates one set the same way.

The run directory is ``$CU_RUNS/NAME`` (default ``~/.cache/cu/runs/NAME``): ``experiment.json``
(the experiment as it was started; a changed file is refused), ``steps/<step>.json`` (a finished
step), ``steps/<step>.lock`` (a step being run), each step's work under its name. ``run NAME``
skips finished steps and resumes the unfinished one (training with ``--resume``, mid-epoch); two
``run NAME`` at once take different steps (another fold), and the pooled evaluation waits for
all. Each evaluation appends one JSON line to ``models/results.jsonl``.

What it replaces: the recipes of ``models/scripts/long_train.sh`` / ``real_train.sh`` (one
function and a case per run, their flags as shell arrays, resumable through ``--resume``) become
files here; their export and ``real_eval.sh`` steps are the ``export``/``detect``/``eval`` steps.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import fcntl
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from .config import InitConfigError, check_init_config, config_path, load_config
from .layout import KittiRoot
from .losses import STAGE2_LOSSES
from .provenance import REPO, portable_meta, portable_path

EXPERIMENTS_DIR = REPO / "models" / "experiments"
RESULTS = REPO / "models" / "results.jsonl"
# The 3DOP val frames: evaluation only, never training (the project rule: val scenes are what it is judged on).
VAL_ROOTS = (REPO.parent / "shared" / "kitti-sample",)


class ExperimentError(ValueError):
    """An experiment file that cannot run as written (the message says which key and why)."""


# ----------------------------------------------------------------------------- the file's schema


@dataclass(frozen=True)
class DataSet:
    """One KITTI-layout set of the training epochs: its frames ``repeat`` times per epoch."""

    root: str
    split: str = "train"
    repeat: int = 1


@dataclass(frozen=True)
class Stage:
    """One ``cumodels.train`` stage: OneCycle to ``lr`` over ``epochs`` epochs; with
    ``bn_stats``, the BatchNorm statistics re-estimated on the data instead (``--bn-stats``: no
    weight moves, ``lr`` is unused)."""

    stage: str
    epochs: int
    lr: float
    batch_size: int | None = None
    bn_stats: bool = False


@dataclass(frozen=True)
class Aug:
    """The real-scan augmentation (``cumodels.train --gt-db`` ...; ``models/scripts/realaug.sh``)."""

    gt_db: str | None = None  # ROOT[:SPLIT]: GT-box sampling from these frames' cars
    gt_target: int = 0
    object_dropout: float = 0.0
    beam_dropout: tuple[float, float] = (0.0, 0.0)  # PROB, SHARE
    point_dropout: float = 0.0
    aug_sets: str = "all"


@dataclass(frozen=True)
class CV:
    """Cross-validation: ``folds`` folds of ``root``'s ``split`` by ``by`` (only ``drive``)."""

    folds: int
    by: str = "drive"
    root: str = "../shared/kitti-real-train"
    split: str = "train"
    groups: str | None = None  # <id> TAB <group> lines; default ROOT/drives.tsv
    bootstrap: int = 1000  # cu eval --bootstrap N (where cu eval has it; 0: none)
    # other experiments (their pooled detections of the same frames) to compare with by the
    # paired bootstrap: cu eval --pred ITS --compare THIS (B - A = this minus it); a string is one
    compare: tuple[str, ...] = ()
    # an experiment without stages whose init bundle was trained on these frames: its detections
    # are in-sample (an optimistic baseline), and its result line says so
    in_sample: bool = False


@dataclass(frozen=True)
class EvalSet:
    """Without ``cv``: the set the result is detected on and evaluated."""

    root: str
    split: str = "val"


@dataclass(frozen=True)
class TrainOpts:
    """How each ``cumodels.train`` process runs (not what it learns)."""

    threads: int = 1
    workers: int = 1
    ckpt_every: int = 100
    ckpt_minutes: float = 10.0
    log_every: int = 10
    max_frames: int | None = None  # smoke runs: the first N frames of the epoch's set only
    device: str | None = None
    fast: bool = False  # cumodels.train --fast (fast_train.py: the same steps up to float rounding)


@dataclass(frozen=True)
class Experiment:
    """An experiment file (see the module doc)."""

    description: str
    init: str | None = None
    config: str | None = None  # default: the init bundle's config
    loss: str = "corner-laplace"
    seed: int = 0
    classes: tuple[str, ...] = ("Car",)
    data: tuple[DataSet, ...] = ()
    stages: tuple[Stage, ...] = ()
    aug: Aug = field(default_factory=Aug)
    cv: CV | None = None
    eval: EvalSet | None = None
    train: TrainOpts = field(default_factory=TrainOpts)
    name: str = ""  # the file's stem (set by load_experiment)


def _convert(tp: Any, value: Any, where: str) -> Any:
    """``value`` as type ``tp`` (dataclasses, ``X | None``, ``tuple[...]``, scalars)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _convert(inner, value, where)
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, where)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ExperimentError(f"{where}: expected a list, got {json.dumps(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ExperimentError(f"{where}: expected {len(args)} values, got {json.dumps(value)}")
        return tuple(_convert(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if tp is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if tp in (int, str, bool) and isinstance(value, tp) and not (tp is int and isinstance(value, bool)):
        return value
    raise ExperimentError(f"{where}: expected {getattr(tp, '__name__', tp)}, got {json.dumps(value)}")


def from_dict(cls: type, data: Any, where: str) -> Any:
    """An instance of dataclass ``cls`` from a JSON object; unknown or missing keys are errors."""
    if not isinstance(data, dict):
        raise ExperimentError(f"{where}: expected an object with keys {[f.name for f in dataclasses.fields(cls)]}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name != "name" or cls is not Experiment}
    unknown = [k for k in data if k not in fields]
    if unknown:
        k = unknown[0]
        near = difflib.get_close_matches(k, fields, 1)
        raise ExperimentError(f"{where}: unknown key {k!r}" + (f" (did you mean {near[0]!r}?)" if near else "")
                              + f"; known keys: {', '.join(fields)}")
    kw = {}
    if cls is CV and isinstance(data.get("compare"), str):
        data = {**data, "compare": [data["compare"]]}  # one experiment
    for name, f in fields.items():
        if name in data:
            kw[name] = _convert(hints[name], data[name], f"{where}.{name}")
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ExperimentError(f"{where}: missing key {name!r}")
    return cls(**kw)


def repo_path(p: str) -> Path:
    """A path of an experiment file: absolute, ``~``, or relative to the repository root."""
    q = Path(os.path.expanduser(p))
    return Path(os.path.normpath(q if q.is_absolute() else (REPO / q)))


def _is_val_root(root: Path) -> bool:
    r = root.resolve()
    return any(r == v.resolve() for v in VAL_ROOTS)


def validate(exp: Experiment) -> None:
    """Errors that would otherwise surface hours into a run (each names its key)."""
    w = exp.name or "experiment"
    if exp.loss not in STAGE2_LOSSES:
        raise ExperimentError(f"{w}.loss: {exp.loss!r} is none of {', '.join(STAGE2_LOSSES)}")
    if not exp.classes:
        raise ExperimentError(f"{w}.classes: name at least one class")
    kinds = [s.stage for s in exp.stages]
    for i, s in enumerate(exp.stages):
        if s.stage not in ("rpn", "rcnn"):
            raise ExperimentError(f"{w}.stages[{i}].stage: {s.stage!r}: expected 'rpn' or 'rcnn'")
        if s.epochs < 1 or not s.lr >= 0 or (s.batch_size is not None and s.batch_size < 1):
            raise ExperimentError(f"{w}.stages[{i}]: epochs >= 1, lr >= 0 and batch_size >= 1 (or null)")
    if "rpn" in kinds and "rcnn" in kinds and kinds.index("rcnn") < max(i for i, k in enumerate(kinds) if k == "rpn"):
        raise ExperimentError(f"{w}.stages: every rpn stage comes before the rcnn stages (the RCNN trains on a frozen RPN)")
    if exp.stages and not exp.data:
        raise ExperimentError(f"{w}.data: stages need training data")
    if not exp.stages and exp.init is None:
        raise ExperimentError(f"{w}: without stages, 'init' is the bundle that detects")
    for i, d in enumerate(exp.data):
        root = repo_path(d.root)
        if _is_val_root(root):
            raise ExperimentError(f"{w}.data[{i}].root: {d.root} holds val frames: never train on them")
        if not root.is_dir():
            raise ExperimentError(f"{w}.data[{i}].root: no directory {root}")
        if d.repeat < 1:
            raise ExperimentError(f"{w}.data[{i}].repeat: must be >= 1")
        if ":" in str(root) or ":" in d.split:
            raise ExperimentError(f"{w}.data[{i}]: ':' in a root or split cannot go into --mix ROOT:SPLIT:REPEAT")
    a = exp.aug
    if a.gt_db is not None and _is_val_root(repo_path(a.gt_db.split(":")[0])):
        raise ExperimentError(f"{w}.aug.gt_db: {a.gt_db} holds val frames: never train on them")
    if not all(0 <= v <= 1 for v in (a.object_dropout, a.point_dropout, *a.beam_dropout)) or a.gt_target < 0:
        raise ExperimentError(f"{w}.aug: dropouts and beam_dropout in [0, 1], gt_target >= 0")
    if exp.init is not None:
        b = repo_path(exp.init)
        if not (b / "model.json").is_file():
            raise ExperimentError(f"{w}.init: {b} is no bundle (no model.json)")
        if exp.stages and not all((b / "torch" / f).is_file() for f in ("rpn.pt", "rcnn.pt")):
            raise ExperimentError(f"{w}.init: {b}/torch/ lacks rpn.pt or rcnn.pt (the weights the stages start from)")
    if exp.stages and exp.stages[0].bn_stats and exp.init is None:
        raise ExperimentError(f"{w}.stages[0].bn_stats: re-estimates the statistics of the init bundle's weights: give 'init'")
    if exp.stages and kinds[0] == "rcnn" and exp.init is None:
        raise ExperimentError(f"{w}.stages: an rcnn stage without an rpn stage needs 'init' (its frozen RPN)")
    cfg_name = config_name(exp)
    try:
        config_path(cfg_name)
    except FileNotFoundError as e:
        raise ExperimentError(f"{w}.config: {e}") from None
    if exp.init is not None and exp.stages:
        try:
            check_init_config(load_config(cfg_name), repo_path(exp.init) / "torch")
        except InitConfigError as e:
            raise ExperimentError(f"{w}.init / {w}.config: {e}") from None
    if exp.stages and "rcnn" not in kinds and exp.init is None:
        raise ExperimentError(f"{w}.init: an rpn-only experiment takes its RCNN from the init bundle")
    if exp.cv is not None:
        c = exp.cv
        if c.by != "drive":
            raise ExperimentError(f"{w}.cv.by: {c.by!r}: only 'drive' (the groups file's second column)")
        if c.folds < 2:
            raise ExperimentError(f"{w}.cv.folds: at least 2")
        if c.bootstrap < 0:
            raise ExperimentError(f"{w}.cv.bootstrap: >= 0")
        cv_root = repo_path(c.root).resolve()
        if not groups_path(c).is_file():
            raise ExperimentError(f"{w}.cv.groups: no file {groups_path(c)}")
        if exp.stages and not any(repo_path(d.root).resolve() == cv_root for d in exp.data):
            raise ExperimentError(f"{w}.data: no entry has cv.root {c.root}: the folds' frames would not be trained on")
        if exp.eval is not None:
            raise ExperimentError(f"{w}: 'eval' and 'cv' exclude each other (cv evaluates the pooled folds)")
        if c.in_sample and exp.stages:
            raise ExperimentError(f"{w}.cv.in_sample: only for an experiment without stages (its folds are out-of-fold)")
        if exp.name and exp.name in c.compare:
            raise ExperimentError(f"{w}.cv.compare: an experiment is not compared with itself")


def config_name(exp: Experiment) -> str:
    """The network config: ``config``, else the init bundle's ``config_name``."""
    if exp.config is not None:
        return exp.config
    if exp.init is None:
        raise ExperimentError(f"{exp.name}.config: give a config (or an init bundle to take it from)")
    return json.loads((repo_path(exp.init) / "model.json").read_text())["config_name"]


def groups_path(c: CV) -> Path:
    return repo_path(c.groups) if c.groups else repo_path(c.root) / "drives.tsv"


def experiment_file(name: str, directory: Path = EXPERIMENTS_DIR) -> Path:
    for ext in (".json", ".toml"):
        p = directory / f"{name}{ext}"
        if p.is_file():
            return p
    known = sorted(p.stem for p in list(directory.glob("*.json")) + list(directory.glob("*.toml")))
    raise ExperimentError(f"no experiment {name!r} in {directory} ({', '.join(known) or 'none there'})")


def read_raw(path: Path) -> dict:
    if path.suffix == ".toml":
        try:
            import tomllib
        except ImportError:  # Python 3.10
            raise ExperimentError(f"{path}: TOML needs Python >= 3.11 (tomllib); write it as .json") from None
        return tomllib.loads(path.read_text())
    return json.loads(path.read_text())


def load_experiment(name: str, directory: Path = EXPERIMENTS_DIR) -> Experiment:
    """The experiment ``directory/NAME.json`` (or ``.toml``), parsed and validated."""
    path = experiment_file(name, directory)
    try:
        raw = read_raw(path)
    except (json.JSONDecodeError, ValueError) as e:
        raise ExperimentError(f"{path}: {e}") from None
    exp = dataclasses.replace(from_dict(Experiment, raw, name), name=name)
    validate(exp)
    return exp


# ----------------------------------------------------------------------------- folds by drive


def read_groups(path: Path) -> dict[str, str]:
    """``<id> TAB <group>`` lines (blank lines and ``#`` comments skipped)."""
    out: dict[str, str] = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) != 2:
            raise ExperimentError(f"{path}:{n}: expected '<id> TAB <group>', got {line!r}")
        out[parts[0]] = parts[1]
    return out


def count_cars(root: Path, fid: str) -> int:
    """Car labels of a frame (DontCare and other classes not counted)."""
    return sum(1 for l in KittiRoot(root).label(fid).read_text().splitlines() if l.split()[:1] == ["Car"])


def assign_folds(ids: list[str], group_of: dict[str, str], weight: dict[str, int], folds: int) -> list[list[str]]:
    """``folds`` disjoint folds of whole groups, balanced by the summed weight (cars): the groups
    by weight, heaviest first (ties by name), each to the fold lightest so far (ties: fewer
    frames, then lower index). Deterministic; each fold's ids in ``ids`` order."""
    missing = [i for i in ids if i not in group_of]
    if missing:
        raise ExperimentError(f"no group (drive) for {len(missing)} frames, e.g. {missing[:3]}")
    groups: dict[str, list[str]] = {}
    for i in ids:
        groups.setdefault(group_of[i], []).append(i)
    if len(groups) < folds:
        raise ExperimentError(f"{folds} folds but only {len(groups)} groups")
    gw = {g: sum(weight[i] for i in m) for g, m in groups.items()}
    load = [(0, 0)] * folds
    fold_of: dict[str, int] = {}
    for g in sorted(groups, key=lambda g: (-gw[g], -len(groups[g]), g)):
        k = min(range(folds), key=lambda k: (load[k], k))
        fold_of[g] = k
        load[k] = (load[k][0] + gw[g], load[k][1] + len(groups[g]))
    return [[i for i in ids if fold_of[group_of[i]] == k] for k in range(folds)]


# ----------------------------------------------------------------------------- steps


@dataclass
class Step:
    """One resumable unit of a run: done when ``steps/<name>.json`` exists."""

    name: str
    fn: Callable[["Runner"], dict]  # does the work, returns what the step's record keeps
    after: tuple[str, ...] = ()


class Runner:
    """The run directory of one experiment and its steps."""

    def __init__(self, exp: Experiment, runs: Path, results: Path = RESULTS, cu: Path | None = None,
                 python: str = sys.executable):
        self.exp, self.dir, self.results, self.python = exp, runs / exp.name, results, python
        self.cu = cu or default_cu()
        self.steps_dir = self.dir / "steps"

    # -- state

    def record(self, step: str) -> dict | None:
        p = self.steps_dir / f"{step}.json"
        return json.loads(p.read_text()) if p.exists() else None

    def _write_json(self, path: Path, obj: Any) -> None:
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(obj, indent=2) + "\n")
        tmp.replace(path)

    def start(self, raw: dict) -> None:
        """Creates the run directory, or checks that it was started with this experiment."""
        self.steps_dir.mkdir(parents=True, exist_ok=True)
        p = self.dir / "experiment.json"
        if p.exists():
            old = json.loads(p.read_text())
            if old != raw:
                keys = sorted(k for k in set(old) | set(raw) if old.get(k) != raw.get(k))
                raise ExperimentError(
                    f"{self.dir} was started with another version of experiment {self.exp.name!r} (keys "
                    f"{', '.join(keys)} differ): give the new version a new name, or remove {self.dir} to start over")
        else:
            self._write_json(p, raw)

    # -- paths

    def fold_dir(self, k: int | None) -> Path:
        return self.dir / (f"fold{k}" if k is not None else "main")

    @property
    def pooled(self) -> Path:
        return self.dir / "oof"

    # -- plan

    def plan(self) -> list[Step]:
        exp = self.exp
        steps: list[Step] = []
        folds = range(exp.cv.folds) if exp.cv else [None]
        if exp.cv:
            steps.append(Step("folds", lambda r: r.write_folds()))
        for k in folds:
            prev = ("folds",) if exp.cv else ()
            last_kind: dict[str, str] = {}
            for i, s in enumerate(exp.stages):
                name = f"{_fold_tag(k)}train{i}-{s.stage}"
                steps.append(Step(name, _bind(Runner.train_step, k, i, dict(last_kind)), prev))
                last_kind[s.stage] = name
                prev = (name,)
            if exp.stages:
                name = f"{_fold_tag(k)}export"
                steps.append(Step(name, _bind(Runner.export_step, k, dict(last_kind)), prev))
                prev = (name,)
            if exp.cv or exp.eval:
                name = f"{_fold_tag(k)}detect"
                steps.append(Step(name, _bind(Runner.detect_step, k), prev))
        if exp.cv or exp.eval:
            steps.append(Step("eval", lambda r: r.eval_step(), tuple(s.name for s in steps if s.name.endswith("detect"))))
        return steps

    # -- folds

    def write_folds(self) -> dict:
        c = self.exp.cv
        assert c is not None
        root = repo_path(c.root)
        ids = KittiRoot(root).read_split(c.split)
        group_of = read_groups(groups_path(c))
        cars = {i: count_cars(root, i) for i in ids}
        folds = assign_folds(ids, group_of, cars, c.folds)
        sd = self.dir / "splits"
        sd.mkdir(exist_ok=True)
        (sd / "all.txt").write_text("".join(i + "\n" for i in ids))
        (sd / "groups.tsv").write_text("".join(f"{i}\t{group_of[i]}\n" for i in ids))
        for k, f in enumerate(folds):
            test = set(f)
            (sd / f"fold{k}-test.txt").write_text("".join(i + "\n" for i in f))
            (sd / f"fold{k}-train.txt").write_text("".join(i + "\n" for i in ids if i not in test))
        summary = [{"fold": k, "frames": len(f), "cars": sum(cars[i] for i in f),
                    "drives": sorted({group_of[i] for i in f})} for k, f in enumerate(folds)]
        self._write_json(self.dir / "folds.json", summary)
        return {"folds": [{k: v for k, v in s.items() if k != "drives"} | {"drives": len(s["drives"])} for s in summary]}

    def fold_split(self, k: int | None, part: str) -> Path:
        return self.dir / "splits" / f"fold{k}-{part}.txt"

    # -- training

    def train_argv(self, k: int | None, i: int, last: dict[str, str]) -> list[str]:
        """The ``cumodels.train`` command of stage ``i`` (of fold ``k``)."""
        exp, s, t = self.exp, self.exp.stages[i], self.exp.train
        out = self.step_dir(f"{_fold_tag(k)}train{i}-{s.stage}")
        cv_root = repo_path(exp.cv.root).resolve() if exp.cv else None
        sets = []
        for d in exp.data:
            root = repo_path(d.root)
            split = str(self.fold_split(k, "train")) if cv_root is not None and root.resolve() == cv_root else d.split
            sets.append((str(root), split, d.repeat))
        argv = [self.python, "-m", "cumodels.train", "--config", config_name(exp), "--loss", exp.loss,
                "--stage", s.stage, "--out", str(out), "--data", sets[0][0], "--train-split", sets[0][1],
                "--data-repeat", str(sets[0][2]), "--lr", repr(s.lr), "--epochs", str(s.epochs),
                "--seed", str(exp.seed), "--threads", str(t.threads), "--workers", str(t.workers),
                "--log-every", str(t.log_every), "--ckpt-every", str(t.ckpt_every),
                "--ckpt-minutes", repr(t.ckpt_minutes), "--resume", "--no-val"]
        for r, sp, rep in sets[1:]:
            argv += ["--mix", f"{r}:{sp}:{rep}"]
        init = self.step_dir(last[s.stage]) if s.stage in last else (
            repo_path(exp.init) / "torch" if exp.init else None)
        if init is not None:
            argv += ["--init", str(init)]
        if s.stage == "rcnn":
            rpn = self.step_dir(last["rpn"]) / "rpn.pt" if "rpn" in last else repo_path(exp.init) / "torch" / "rpn.pt"
            argv += ["--rpn", str(rpn)]
        if s.batch_size:
            argv += ["--batch-size", str(s.batch_size)]
        if s.bn_stats:
            argv += ["--bn-stats"]
        if t.max_frames:
            argv += ["--max-frames", str(t.max_frames)]
        if t.device:
            argv += ["--device", t.device]
        if t.fast:
            argv += ["--fast"]
        a = exp.aug
        if a.gt_db:
            root, _, split = a.gt_db.partition(":")
            split = split or "train"
            if cv_root is not None and repo_path(root).resolve() == cv_root:
                split = str(self.fold_split(k, "train"))  # no held-out car is pasted into training
            argv += ["--gt-db", f"{repo_path(root)}:{split}", "--gt-target", str(a.gt_target)]
        if a.object_dropout:
            argv += ["--object-dropout", repr(a.object_dropout)]
        if any(a.beam_dropout):
            argv += ["--beam-dropout", f"{a.beam_dropout[0]!r}:{a.beam_dropout[1]!r}"]
        if a.point_dropout:
            argv += ["--point-dropout", repr(a.point_dropout)]
        if a.aug_sets != "all":
            argv += ["--aug-sets", a.aug_sets]
        return argv

    def step_dir(self, step: str) -> Path:
        return self.dir / step

    def train_step(self, k: int | None, i: int, last: dict[str, str]) -> dict:
        s = self.exp.stages[i]
        out = self.step_dir(f"{_fold_tag(k)}train{i}-{s.stage}")
        out.mkdir(parents=True, exist_ok=True)
        argv = self.train_argv(k, i, last)
        t = self.exp.train
        env = {**os.environ, "OMP_NUM_THREADS": str(t.threads), "OPENBLAS_NUM_THREADS": str(t.threads),
               "PYTHONPATH": os.pathsep.join([str(REPO / "models" / "src"), os.environ.get("PYTHONPATH", "")])}
        t0 = time.time()
        run_logged(argv, out / "train.out", env=env, cwd=REPO / "models")
        if not (out / f"{s.stage}.pt").exists():
            raise RuntimeError(f"{out}: cumodels.train ended without {s.stage}.pt (stopped?): run again to resume")
        epochs = [json.loads(l) for l in (out / "log.jsonl").read_text().splitlines() if '"event": "epoch"' in l]
        return {"seconds": round(time.time() - t0, 1), "out": portable_path(out),
                "epoch_seconds": [e.get("seconds") for e in epochs if e.get("stage") == s.stage],
                "command": " ".join(argv[1:])}

    def export_step(self, k: int | None, last: dict[str, str]) -> dict:
        """A bundle of the last RPN and RCNN (the init's where a network was not trained)."""
        src = self.step_dir(f"{_fold_tag(k)}export") / "src"
        src.mkdir(parents=True, exist_ok=True)
        init = repo_path(self.exp.init) / "torch" if self.exp.init else None
        final = self.step_dir(last.get("rcnn") or last["rpn"])
        for net in ("rpn", "rcnn"):
            w = self.step_dir(last[net]) / f"{net}.pt" if net in last else init / f"{net}.pt"  # type: ignore[operator]
            if net == "rpn" and "rpn" not in last and "rcnn" in last:
                w = final / "rpn.pt"  # the RCNN stage copied its frozen RPN
            shutil.copyfile(w, src / f"{net}.pt")
        for f in ("config.json", "meta.json"):
            shutil.copyfile(final / f, src / f)
        bundle = self.step_dir(f"{_fold_tag(k)}export") / "bundle"
        env = {**os.environ, "OMP_NUM_THREADS": str(self.exp.train.threads),
               "PYTHONPATH": os.pathsep.join([str(REPO / "models" / "src"), os.environ.get("PYTHONPATH", "")])}
        run_logged([self.python, "-m", "cumodels.export", str(src), "--out", str(bundle)],
                   self.step_dir(f"{_fold_tag(k)}export") / "export.out", env=env, cwd=REPO / "models")
        return {"bundle": portable_path(bundle)}

    def bundle(self, k: int | None) -> Path:
        if self.exp.stages:
            return self.step_dir(f"{_fold_tag(k)}export") / "bundle"
        return repo_path(self.exp.init)  # type: ignore[arg-type]

    # -- detection and evaluation

    def eval_set(self) -> tuple[Path, Path]:
        """The evaluated root and its id list (all the cv frames, or ``eval``'s split)."""
        if self.exp.cv:
            return repo_path(self.exp.cv.root), self.dir / "splits" / "all.txt"
        e = self.exp.eval
        assert e is not None
        return repo_path(e.root), KittiRoot(repo_path(e.root)).resolve_split(e.split)

    def detect_step(self, k: int | None) -> dict:
        root, all_ids = self.eval_set()
        ids = KittiRoot(root).read_split(str(self.fold_split(k, "test") if k is not None else all_ids))
        need_cu(self.cu)
        self.pooled.mkdir(parents=True, exist_ok=True)
        scans = [str(KittiRoot(root).velodyne(i)) for i in ids]
        t0 = time.time()
        run_logged([str(self.cu), "detect", *scans, "--model", str(self.bundle(k)), "--out", str(self.pooled),
                    "--jobs", str(max(1, self.exp.train.threads)), "-q"], self.dir / f"{_fold_tag(k)}detect.out")
        missing = [i for i in ids if not (self.pooled / f"{i}.txt").exists()]
        if missing:
            raise RuntimeError(f"cu detect wrote no result for {len(missing)} frames, e.g. {missing[:3]}")
        return {"frames": len(ids), "seconds": round(time.time() - t0, 1), "bundle": portable_path(self.bundle(k))}

    def eval_step(self) -> dict:
        root, ids = self.eval_set()
        need_cu(self.cu)
        report_p = self.dir / "eval.json"
        argv = [str(self.cu), "eval", "--data", str(root), "--split", str(ids), "--pred", str(self.pooled),
                "--classes", ",".join(self.exp.classes), "--json", str(report_p), "-q"]
        boot = None
        if self.exp.cv and self.exp.cv.bootstrap:
            if cu_eval_has(self.cu, "--bootstrap") and cu_eval_has(self.cu, "--groups"):
                boot = self.exp.cv.bootstrap
                argv += ["--bootstrap", str(boot), "--groups", str(self.dir / "splits" / "groups.tsv")]
            else:
                print("experiment: this cu eval has no --bootstrap/--groups: evaluating without", file=sys.stderr)
        run_logged(argv, self.dir / "eval.out")
        report = json.loads(report_p.read_text())
        line = self.result_line(report, boot)
        if self.exp.cv and self.exp.cv.compare:
            line["compare"] = [self.compare(other, root, ids, boot) for other in self.exp.cv.compare]
        with open(self.results, "a") as f:
            f.write(json.dumps(line) + "\n")
        return {"eval": portable_path(report_p), "results": portable_path(self.results)}

    def compare(self, other: str, root: Path, ids: Path, boot: int | None) -> dict:
        """The paired bootstrap of experiment ``other``'s pooled detections (A) against this
        one's (B) on the same frames, or why there is none."""
        base = self.dir.parent / other
        if not (base / "steps" / "eval.json").exists():
            return {"against": other, "skipped": f"{other} has not finished: run it, then this eval again"}
        if boot is None or not cu_eval_has(self.cu, "--compare"):
            return {"against": other, "skipped": "this cu eval has no --bootstrap/--compare"}
        out = self.dir / f"compare-{other}.json"
        run_logged([str(self.cu), "eval", "--data", str(root), "--split", str(ids), "--pred", str(base / "oof"),
                    "--compare", str(self.pooled), "--classes", ",".join(self.exp.classes), "--bootstrap",
                    str(boot), "--groups", str(self.dir / "splits" / "groups.tsv"), "--json", str(out), "-q"],
                   self.dir / f"compare-{other}.out")
        rep = json.loads(out.read_text())
        found = {c: {m: [{k: v for k, v in d.items() if not isinstance(v, list)} for d in per]
                     for m, per in ms.items()} for c, ms in rep.get("found", {}).items()}
        return portable_meta({"against": other, "a": other, "b": self.exp.name, "note": "difference: B - A",
                              "difference": rep.get("difference"), "bootstrap": rep.get("bootstrap"),
                              "found": found, "json": str(out)})  # found: GT counts (the lists in json)

    def result_line(self, report: dict, bootstrap: int | None) -> dict:
        exp = self.exp
        raw = json.loads((self.dir / "experiment.json").read_text())
        line = {
            "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "experiment": exp.name,
            "description": exp.description,
            "measure": (f"in-sample (the bundle trained on them), {report.get('frames')} frames of "
                        f"{exp.cv.root}:{exp.cv.split}" if exp.cv and exp.cv.in_sample else
                        f"out-of-fold, {exp.cv.folds} folds by {exp.cv.by}, {report.get('frames')} frames of "
                        f"{exp.cv.root}:{exp.cv.split}" if exp.cv else
                        f"{exp.eval.root}:{exp.eval.split}"),  # type: ignore[union-attr]
            "init": exp.init, "config": config_name(exp), "loss": exp.loss,
            "stages": [dataclasses.asdict(s) for s in exp.stages],
            "ap": report.get("ap"), "frames": report.get("frames"), "gt": report.get("gt"),
            "detections": report.get("detections"),
            "bootstrap": bootstrap,
            "experiment_sha256": hashlib.sha256(json.dumps(raw, sort_keys=True).encode()).hexdigest()[:16],
            "git": git_head(),
            "run_dir": portable_path(self.dir),
        }
        extra = {k: v for k, v in report.items() if k not in ("ap", "frames", "gt", "detections")}
        if extra:
            line["report"] = extra  # e.g. the bootstrap's intervals
        folds = self.dir / "folds.json"
        if folds.exists():
            line["folds"] = [{k: v for k, v in f.items() if k != "drives"} for f in json.loads(folds.read_text())]
        return portable_meta(line)

    # -- running

    def run(self, only_fold: int | None = None, wait: bool = True) -> bool:
        """Runs every step not yet done (of fold ``only_fold`` only, if given); True when all are."""
        steps = self.plan()
        if only_fold is not None:
            tag = _fold_tag(only_fold)
            steps = [s for s in steps if s.name == "folds" or s.name.startswith(tag)]
        done = {s.name for s in steps if self.record(s.name)}
        while True:
            progressed, blocked = False, False
            for s in steps:
                if s.name in done:
                    continue
                if any(a not in done and not self.record(a) for a in s.after):
                    blocked = True
                    continue
                with StepLock(self.steps_dir / f"{s.name}.lock") as got:
                    if not got:
                        blocked = True  # another `run NAME` has it
                        continue
                    if self.record(s.name):
                        done.add(s.name)
                        continue
                    print(f"experiment {self.exp.name}: {s.name} ...", file=sys.stderr, flush=True)
                    t0 = time.time()
                    rec = s.fn(self)
                    rec = {"step": s.name, "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                           "wall_seconds": round(time.time() - t0, 1), **rec}
                    self._write_json(self.steps_dir / f"{s.name}.json", rec)
                    done.add(s.name)
                    progressed = True
            if all(s.name in done for s in steps):
                return True
            if not progressed:
                if not blocked or not wait:
                    return False
                time.sleep(20)  # another process holds a step this one needs

    def status(self) -> list[tuple[str, str, str]]:
        """``(step, done|running|pending, detail)`` of each step."""
        out = []
        for s in self.plan():
            rec = self.record(s.name)
            if rec:
                out.append((s.name, "done", f"{rec.get('wall_seconds', '?')} s, {rec.get('finished', '')}"))
                continue
            lock = self.steps_dir / f"{s.name}.lock"
            state = "running" if lock.exists() and StepLock.held(lock) else "pending"
            detail = ""
            log = self.step_dir(s.name) / "log.jsonl"
            if log.exists():
                last = [json.loads(l) for l in log.read_text().splitlines()[-20:] if l.strip()]
                prog = [r for r in last if "batch" in r and "of" in r]
                if prog:
                    r = prog[-1]
                    detail = f"epoch {r['epoch']} batch {r['batch']}/{r['of']}, step {r['step']}, loss {r['loss']:.3f}"
                elif last:
                    detail = f"{last[-1].get('event', '')} epoch {last[-1].get('epoch', '')}"
            out.append((s.name, state, detail))
        return out


def _fold_tag(k: int | None) -> str:
    return f"fold{k}-" if k is not None else ""


def _bind(fn: Callable[..., dict], *args: Any) -> Callable[[Runner], dict]:
    return lambda r: fn(r, *args)


class StepLock:
    """An exclusive, non-blocking ``flock`` on a step's lock file (released on exit or death)."""

    def __init__(self, path: Path):
        self.path, self.fd = path, -1

    def __enter__(self) -> bool:
        self.fd = os.open(self.path, os.O_CREAT | os.O_RDWR, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self.fd)
            self.fd = -1
            return False
        os.ftruncate(self.fd, 0)
        os.write(self.fd, f"{os.getpid()}\n".encode())
        return True

    def __exit__(self, *exc: Any) -> None:
        if self.fd >= 0:
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)

    @staticmethod
    def held(path: Path) -> bool:
        fd = os.open(path, os.O_RDWR)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            fcntl.flock(fd, fcntl.LOCK_UN)
            return False
        except BlockingIOError:
            return True
        finally:
            os.close(fd)


# ----------------------------------------------------------------------------- processes


def run_logged(argv: list[str], log: Path, env: dict | None = None, cwd: Path | None = None) -> None:
    """Runs ``argv`` with its output appended to ``log``; SIGTERM / SIGINT to this process are
    passed on (training then checkpoints and stops) and the child is waited for."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "ab") as f:
        f.write(f"\n$ {' '.join(argv)}\n".encode())
        f.flush()
        # its own session: a terminal's Ctrl-C reaches this process only, which passes on one
        # SIGTERM (two signals at once would make training stop without its checkpoint)
        p = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, env=env, cwd=cwd, start_new_session=True)

        def forward(signum, _frame):
            p.send_signal(signal.SIGTERM)

        old = {s: signal.signal(s, forward) for s in (signal.SIGTERM, signal.SIGINT)}
        try:
            rc = p.wait()
        finally:
            for s, h in old.items():
                signal.signal(s, h)
    if rc != 0:
        tail = log.read_text(errors="replace").splitlines()[-15:]
        raise RuntimeError(f"{argv[0]} {argv[1] if len(argv) > 1 else ''} ... exited {rc}; its log {log}:\n"
                           + "\n".join(tail))


def default_cu() -> Path:
    """``$CU``, else the release binary of ``$CARGO_TARGET_DIR`` (default ``~/.cache/cu/target``)."""
    if os.environ.get("CU"):
        return Path(os.environ["CU"])
    target = os.environ.get("CARGO_TARGET_DIR") or os.path.expanduser("~/.cache/cu/target")
    return Path(target) / "release" / "cu"


def need_cu(cu: Path) -> None:
    if not os.access(cu, os.X_OK):
        raise RuntimeError(f"no cu binary at {cu}: `make release` (or set CU)")


_HELP: dict[str, str] = {}


def cu_eval_has(cu: Path, flag: str) -> bool:
    """Whether ``cu eval --help`` lists ``flag``."""
    key = str(cu)
    if key not in _HELP:
        r = subprocess.run([str(cu), "eval", "--help"], capture_output=True, text=True)
        _HELP[key] = r.stdout + r.stderr
    return flag in _HELP[key].split() or f"{flag} " in _HELP[key] or f"{flag}=" in _HELP[key]


def git_head() -> str | None:
    try:
        r = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True)
        dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True).stdout.strip()
        return r.stdout.strip() + ("-dirty" if dirty else "") if r.returncode == 0 else None
    except OSError:
        return None


def runs_dir() -> Path:
    """``$CU_RUNS``, else ``~/.cache/cu/runs``."""
    return Path(os.environ.get("CU_RUNS") or os.path.expanduser("~/.cache/cu/runs"))


# ----------------------------------------------------------------------------- the results table

TABLE_BEGIN = "<!-- results:begin -->"
TABLE_END = "<!-- results:end -->"


def _ap_mod(line: dict, metric: str) -> float | None:
    try:
        return float(line["ap"]["Car"][metric]["R40"][1])
    except (KeyError, IndexError, TypeError, ValueError):
        return None


def _interval_mod(line: dict, metric: str) -> tuple[float, float] | None:
    try:
        lo, hi = line["report"]["interval"]["Car"][metric]["R40"][1]
        return float(lo), float(hi)
    except (KeyError, IndexError, TypeError, ValueError):
        return None


def _paired_mod(line: dict) -> list[str]:
    """The line's paired comparisons as ``B - A [interval] vs A`` (Car 3D R40 moderate)."""
    comps = line.get("compare") or []
    out = []
    for c in [comps] if isinstance(comps, dict) else comps:
        try:
            d = c["difference"]["Car"]["3d"]["R40"][1]
            out.append(f"{d['diff']:+.2f} [{d['interval'][0]:+.1f}, {d['interval'][1]:+.1f}] vs `{c['against']}`")
        except (KeyError, IndexError, TypeError, ValueError):
            continue
    return out


def results_table(lines: list[dict]) -> str:
    """A Markdown table of result lines (``results.jsonl``), one row per line in file order:
    experiment, measure, pooled Car 3D R40 moderate with its 95 % interval (the line's
    ``report.interval``, where the evaluation had ``--bootstrap``), BEV R40 moderate, the paired
    differences of ``cv.compare`` (this minus the other, with the paired bootstrap's interval), frames."""
    rows = ["| experiment | measure | Car 3D R40 mod [95 % interval] | BEV R40 mod | paired 3D difference | frames |",
            "| --- | --- | --- | --- | --- | --- |"]
    for line in lines:
        name = line.get("experiment") or line.get("recipe") or "?"
        ap3 = _ap_mod(line, "3d")
        iv = _interval_mod(line, "3d")
        cell = "-" if ap3 is None else f"{ap3:.2f}"
        if ap3 is not None and iv is not None:
            cell += f" [{iv[0]:.1f}, {iv[1]:.1f}]"
        bev = _ap_mod(line, "bev")
        measure = str(line.get("measure", "")).replace("|", "\\|")
        frames = line.get("frames")
        paired = "; ".join(_paired_mod(line)) or "-"
        rows.append(f"| `{name}` | {measure} | {cell} | {'-' if bev is None else f'{bev:.2f}'} | {paired} | "
                    f"{'-' if frames is None else frames} |")
    return "\n".join(rows) + "\n"


def read_results(path: Path) -> list[dict]:
    """The JSON lines of ``path`` (blank lines skipped; none when the file is missing)."""
    if not path.exists():
        return []
    out = []
    for i, raw in enumerate(path.read_text().splitlines(), 1):
        if raw.strip():
            try:
                out.append(json.loads(raw))
            except json.JSONDecodeError as e:
                raise ExperimentError(f"{path}:{i}: not a JSON line ({e})") from None
    return out


def write_table(doc: Path, table: str) -> None:
    """Replaces what lies between ``TABLE_BEGIN`` and ``TABLE_END`` in ``doc`` with ``table``."""
    text = doc.read_text()
    b, e = text.find(TABLE_BEGIN), text.find(TABLE_END)
    if b < 0 or e < b:
        raise ExperimentError(f"{doc}: no {TABLE_BEGIN} ... {TABLE_END} markers")
    new = text[:b + len(TABLE_BEGIN)] + "\n" + table + text[e:]
    if new != text:
        doc.write_text(new)


# ----------------------------------------------------------------------------- CLI


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cumodels.experiment", description=__doc__.split("\n")[0])
    ap.add_argument("--experiments", type=Path, default=EXPERIMENTS_DIR, help="where NAME.json files are")
    ap.add_argument("--runs", type=Path, help="run directories' parent (default $CU_RUNS or ~/.cache/cu/runs)")
    ap.add_argument("--results", type=Path, default=RESULTS, help="the JSON-lines file results are appended to")
    ap.add_argument("--cu", type=Path, help="the cu binary (default $CU, or the release build)")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run (or resume) an experiment")
    r.add_argument("name")
    r.add_argument("--fold", type=int, help="only this fold's steps (e.g. one process per fold)")
    r.add_argument("--no-wait", action="store_true", help="return instead of waiting for steps another process holds")
    s = sub.add_parser("status", help="each step of an experiment: done, running or pending")
    s.add_argument("name")
    sub.add_parser("list", help="the experiments and how far each is")
    c = sub.add_parser("check", help="parse and validate an experiment, print its plan and commands")
    c.add_argument("name")
    t = sub.add_parser("table", help="the results (--results) as a Markdown table")
    t.add_argument("--write", type=Path, metavar="FILE",
                   help=f"replace the table between {TABLE_BEGIN} and {TABLE_END} in FILE instead of printing it")
    a = ap.parse_args(argv)
    runs = a.runs or runs_dir()
    try:
        if a.cmd == "table":
            table = results_table(read_results(a.results))
            if a.write:
                write_table(a.write, table)
            else:
                sys.stdout.write(table)
            return 0
        if a.cmd == "list":
            files = sorted(list(a.experiments.glob("*.json")) + list(a.experiments.glob("*.toml")))
            for p in files:
                try:
                    exp = load_experiment(p.stem, a.experiments)
                except ExperimentError as e:
                    print(f"{p.stem:24s} INVALID: {e}")
                    continue
                st = Runner(exp, runs, a.results, a.cu).status() if (runs / exp.name).exists() else []
                n = len(Runner(exp, runs, a.results, a.cu).plan())
                ndone = sum(1 for x in st if x[1] == "done")
                print(f"{p.stem:24s} {ndone}/{n} steps  {exp.description}")
            return 0
        exp = load_experiment(a.name, a.experiments)
        runner = Runner(exp, runs, a.results, a.cu)
        if a.cmd == "check":
            for step in runner.plan():
                print(step.name, "after", ",".join(step.after) or "-")
            return 0
        if a.cmd == "status":
            print(f"{exp.name}: {exp.description}\nrun dir {runner.dir}")
            for name, state, detail in runner.status():
                print(f"  {name:28s} {state:8s} {detail}")
            return 0
        runner.start(read_raw(experiment_file(a.name, a.experiments)))
        ok = runner.run(a.fold, wait=not a.no_wait)
        print(f"experiment {exp.name}: {'done' if ok else 'not finished (steps held by another run)'}; {runner.dir}",
              file=sys.stderr)
        return 0 if ok else 3
    except ExperimentError as e:
        print(f"experiment: {e}", file=sys.stderr)
        return 2
    except RuntimeError as e:  # a step failed; its log is named
        print(f"experiment {a.name}: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
