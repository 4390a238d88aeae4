"""The experiment file's schema, its sources of weights and data, and its validation.

An experiment is ``models/experiments/NAME.json`` (or ``.toml``) with the keys of
:class:`Experiment`; :mod:`cumodels.experiment` runs it (its module doc describes the keys and
the steps). This module reads a file into frozen dataclasses (:mod:`cumodels.schema`: unknown keys
are refused with the known ones named), resolves what it names, and refuses what would fail hours
into a run (:func:`validate`, each error naming its key).

**Weights** (``init``, ``rpn``) name one of:

* a bundle directory (``model.json``; its ``torch/{rpn,rcnn}.pt`` are the weights), relative to
  the repository root;
* ``git:NAME``: the bundle once committed as ``models/NAME``, restored from the git history into
  ``~/.cache/cu/models/NAME`` (:func:`restore_bundle`; ``models/scripts/removed_bundle.sh``);
* ``experiment:NAME``: the final weights of experiment ``NAME`` (its ``export`` step's
  ``RUN/export/src``); it must have run (one variant), and this one's config must take its
  weights. An experiment with ``cv`` hands on its weights fold by fold, to an experiment with the
  same ``cv`` folds only (fold ``k`` starts from its ``RUN/foldK-export/src``): a recipe of two
  chained trainings is two experiments, and no fold sees its test drives.

**Data roots** (``data[].root``, ``eval[].root``, ``cv.root``, ``aug.gt_db``) are paths, or
``dataset:NAME`` for an entry of ``models/datasets.json`` (:class:`Dataset`): its root, and for a
synthetic set the ``cu synth`` flags that make it when it is missing (:class:`Synth`), so that a
recipe's data prerequisite is part of the recipe.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .config import (
    RPN_KEYS,
    SYNTH_VAL_FRACTION_3DOP,
    ConfigError,
    NetConfig,
    config_path,
    describe_diff,
    load_config,
    network_diff,
)
from .layout import KittiRoot
from .losses import STAGE2_LOSSES
from .provenance import REPO
from .schema import SchemaError, parse

EXPERIMENTS_DIR = REPO / "models" / "experiments"
DATASETS = REPO / "models" / "datasets.json"
RESTORED = Path(os.path.expanduser("~/.cache/cu/models"))
# The 3DOP val frames: evaluation only, never training (the project rule: val scenes are what it is judged on).
VAL_ROOTS = (REPO.parent / "shared" / "kitti-sample",)


class ExperimentError(SchemaError):
    """An experiment file that cannot run as written (the message says which key and why)."""


# ----------------------------------------------------------------------------- the file's schema


@dataclass(frozen=True)
class DataSet:
    """One KITTI-layout set of the training epochs: its frames ``repeat`` times per epoch.
    ``split``: a split of the root (``ImageSets/SPLIT.txt``) or an id-list file (repository
    path); ``first``: only its first N ids."""

    root: str
    split: str = "train"
    repeat: int = 1
    first: int | None = None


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
    """The real-scan augmentation (``cumodels.train --gt-db`` ..., ``cumodels.realaug``)."""

    gt_db: str | None = None  # ROOT[:SPLIT]: GT-box sampling from these frames' cars
    gt_target: int = 0
    object_dropout: float = 0.0
    beam_dropout: tuple[float, float] = (0.0, 0.0)  # PROB, SHARE
    point_dropout: float = 0.0
    aug_sets: str = "all"  # which sets get it: all, mix, or set numbers (0 = the first data entry)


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
    compare: str | tuple[str, ...] = ()
    # an experiment without stages whose init bundle was trained on these frames: its detections
    # are in-sample (an optimistic baseline), and its result line says so
    in_sample: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.compare, str):
            object.__setattr__(self, "compare", (self.compare,))


@dataclass(frozen=True)
class EvalSet:
    """Without ``cv``: a set the result is detected on and evaluated (``first``: its first N
    ids; ``name``: its label in step names and results, default the root's dataset or folder
    name and the split)."""

    root: str
    split: str = "val"
    first: int | None = None
    name: str | None = None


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
    save_epochs: bool = False  # cumodels.train --save-epochs: the weights after every epoch


@dataclass(frozen=True)
class Experiment:
    """An experiment file (see the module doc of :mod:`cumodels.experiment`)."""

    description: str
    init: str | None = None
    rpn: str | None = None  # the frozen RPN of the rcnn stages and the bundle, default the init's
    config: str | None = None  # default: the init's config
    loss: str | tuple[str, ...] = "corner-laplace"  # several: trained side by side (one rcnn stage)
    seed: int = 0
    classes: tuple[str, ...] = ("Car",)
    data: tuple[DataSet, ...] = ()
    stages: tuple[Stage, ...] = ()
    aug: Aug = field(default_factory=Aug)
    cv: CV | None = None
    eval: EvalSet | tuple[EvalSet, ...] | None = None
    eval_epochs: tuple[int, ...] = ()  # also evaluate the last stage's weights after these epochs
    train: TrainOpts = field(default_factory=TrainOpts)
    name: str = ""  # the file's stem (set by load_experiment)

    @property
    def losses(self) -> tuple[str, ...]:
        return (self.loss,) if isinstance(self.loss, str) else self.loss

    @property
    def eval_sets(self) -> tuple[EvalSet, ...]:
        if self.eval is None:
            return ()
        return (self.eval,) if isinstance(self.eval, EvalSet) else self.eval


@dataclass(frozen=True)
class Synth:
    """``cu synth`` flags of a synthetic set (``val_fraction`` ``"3dop"``: 3712 train / 3769 val
    of 7481 frames, ``config.SYNTH_VAL_FRACTION_3DOP``; ``layouts``: a KITTI root whose label
    files lay out the frames, ``cu synth --layouts``; ``car_roof_gap``: ``cu synth
    --car-roof-gap``, metres, 0 for the frames without it)."""

    frames: int
    seed: int
    val_fraction: float | str = 0.5
    label_noise: str = "none"
    layouts: str | None = None
    car_roof_gap: float = 0.0

    def fraction(self) -> float:
        if isinstance(self.val_fraction, str):
            return SYNTH_VAL_FRACTION_3DOP
        return float(self.val_fraction)

    def argv(self, cu: Path, out: Path) -> list[str]:
        """The ``cu synth`` command that writes this set into ``out``."""
        a = [str(cu), "synth", "-q", "--out", str(out), "--frames", str(self.frames), "--seed", str(self.seed),
             "--val-fraction", repr(self.fraction()), "--label-noise", self.label_noise]
        a += ["--car-roof-gap", repr(float(self.car_roof_gap))] if self.car_roof_gap else []
        return a + (["--layouts", str(repo_path(self.layouts))] if self.layouts else [])


@dataclass(frozen=True)
class Dataset:
    """An entry of ``models/datasets.json``: a root, and how it is made when it is synthetic
    (without ``synth``: a prerequisite the description says how to get)."""

    description: str
    root: str
    synth: Synth | None = None


def from_dict(cls: type, data: Any, where: str) -> Any:
    """An instance of dataclass ``cls`` from a JSON object; unknown or missing keys are errors."""
    return parse(cls, data, where, ExperimentError, exclude=("name",) if cls is Experiment else ())


def repo_path(p: str) -> Path:
    """A path of an experiment file: absolute, ``~``, or relative to the repository root."""
    q = Path(os.path.expanduser(p))
    return Path(os.path.normpath(q if q.is_absolute() else (REPO / q)))


# ----------------------------------------------------------------------------- datasets


@functools.lru_cache(maxsize=4)
def _datasets(path: Path, mtime: float) -> dict[str, Dataset]:
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ExperimentError(f"{path}: not JSON ({e})") from None
    if not isinstance(raw, dict):
        raise ExperimentError(f"{path}: expected an object of NAME: dataset")
    return {k: from_dict(Dataset, v, f"{path}: {k}") for k, v in raw.items() if not k.startswith("//")}


def datasets(path: Path | None = None) -> dict[str, Dataset]:
    """The named datasets of ``path`` (default :data:`DATASETS`; keys beginning ``//`` are comments)."""
    path = path or DATASETS
    return _datasets(path, path.stat().st_mtime) if path.exists() else {}


def dataset_of(text: str, where: str) -> tuple[Path, Dataset | None]:
    """A data root's path and, for ``dataset:NAME``, its entry."""
    if text.startswith("dataset:"):
        name = text.split(":", 1)[1]
        known = datasets()
        if name not in known:
            raise ExperimentError(f"{where}: no dataset {name!r} in {DATASETS} ({', '.join(sorted(known)) or 'none'})")
        d = known[name]
        return repo_path(d.root), d
    return repo_path(text), None


def root_of(text: str) -> Path:
    """A data root's path (``dataset:NAME`` resolved)."""
    return dataset_of(text, "root")[0]


def root_label(text: str) -> str:
    """A short name of a root: its dataset name, else its folder name."""
    return text.split(":", 1)[1] if text.startswith("dataset:") else repo_path(text).name


def split_ref(split: str) -> str:
    """A split as ``cumodels.train`` / ``cu`` take it: an id-list file as an absolute path."""
    if "/" in split or split.endswith(".txt"):
        return str(repo_path(split))
    return split


def gt_db_parts(text: str) -> tuple[str, str]:
    """``aug.gt_db``'s root and split: ``ROOT[:SPLIT]`` or ``dataset:NAME[:SPLIT]`` (default train)."""
    head = ""
    if text.startswith("dataset:"):
        head, text = "dataset:", text[len("dataset:"):]
    root, _, split = text.partition(":")
    return head + root, split or "train"


def eval_set_name(e: EvalSet) -> str:
    if e.name:
        return e.name
    split = Path(e.split).stem if ("/" in e.split or e.split.endswith(".txt")) else e.split
    return f"{root_label(e.root)}-{split}" + (f"-first{e.first}" if e.first else "")


# ----------------------------------------------------------------------------- weights


@dataclass(frozen=True)
class Source:
    """Where weights come from: ``bundle`` (a path), ``git`` (a removed bundle) or ``experiment``."""

    kind: str
    name: str

    @staticmethod
    def of(text: str) -> "Source":
        for kind in ("git", "experiment"):
            if text.startswith(kind + ":"):
                return Source(kind, text.split(":", 1)[1])
        return Source("bundle", text)


def _git(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", "-C", str(REPO), *args], capture_output=True)


@functools.lru_cache(maxsize=1)
def history_available() -> bool:
    """Whether this checkout has the git history that ``git:NAME`` sources are restored from
    (not a shallow clone, not an export without ``.git``). Without it, validation leaves those
    sources unchecked and running one fails with :data:`NO_HISTORY`."""
    r = _git("rev-parse", "--is-shallow-repository")
    return r.returncode == 0 and r.stdout.decode().strip() == "false"


NO_HISTORY = "needs the git history of models/ (this checkout is shallow or has no .git: `git fetch --unshallow`)"


@functools.lru_cache(maxsize=32)
def removed_rev(name: str) -> str | None:
    """The commit whose tree last held ``models/NAME`` (the parent of its removal; HEAD while it
    is there), or None when the history has none."""
    gone = _git("log", "-1", "--diff-filter=D", "--format=%H", "--", f"models/{name}/model.json").stdout.decode().strip()
    rev = f"{gone}^" if gone else "HEAD"
    return rev if _git("cat-file", "-e", f"{rev}:models/{name}/model.json").returncode == 0 else None


def _in_tree(rev: str, path: str, hops: int = 0) -> str | None:
    """``path`` in the tree of ``rev`` with its symbolic links followed (None: not there)."""
    parts = path.split("/")
    for i in range(1, len(parts) + 1):
        head = "/".join(parts[:i])
        entry = _git("ls-tree", rev, "--", head).stdout.decode().split(maxsplit=3)
        if len(entry) < 4 or entry[3].strip() != head:
            return None
        if entry[0] == "120000":  # a link (lite8k/torch -> ../lite/torch)
            target = _git("cat-file", "-p", entry[2]).stdout.decode().strip()
            new = os.path.normpath(os.path.join(os.path.dirname(head), target))
            rest = "/".join(parts[i:])
            return _in_tree(rev, f"{new}/{rest}" if rest else new, hops + 1) if hops < 8 else None
    return path


def git_has(name: str, rel: str) -> bool:
    """Whether the removed bundle ``NAME`` had the file ``rel`` (links followed)."""
    rev = removed_rev(name)
    return rev is not None and _in_tree(rev, f"models/{name}/{rel}") is not None


def git_model_json(name: str) -> dict:
    rev = removed_rev(name)
    if rev is None:
        raise ExperimentError(f"git:{name}: no models/{name} in the git history")
    return json.loads(_git("show", f"{rev}:models/{name}/model.json").stdout)


def restore_bundle(name: str) -> Path:
    """``~/.cache/cu/models/NAME``: the bundle once committed as ``models/NAME``, restored from
    the git history once (``models/scripts/removed_bundle.sh``)."""
    out = RESTORED / name
    if not (out / "model.json").is_file():
        if not history_available():
            raise RuntimeError(f"git:{name}: {NO_HISTORY}")
        r = subprocess.run([str(REPO / "models" / "scripts" / "removed_bundle.sh"), name], capture_output=True,
                           text=True, env={**os.environ, "OUT": str(out)})
        if r.returncode != 0:
            raise RuntimeError(f"git:{name}: {r.stderr.strip() or 'removed_bundle.sh failed'}")
    for link in [q for q in out.rglob("*") if q.is_symlink() and not q.exists()]:
        # a file shared with a sibling bundle (lite8k-longreal/torch/rpn.pt -> ../../lite/torch/rpn.pt)
        target = Path(os.path.normpath(link.parent / os.readlink(link)))
        if target.is_relative_to(RESTORED) and target.relative_to(RESTORED).parts[0] != name:
            restore_bundle(target.relative_to(RESTORED).parts[0])
    return out


def same_folds(a: "CV | None", b: "CV | None") -> bool:
    """Whether two cross-validations split the same frames into the same folds (fold ``k`` of
    one then starts from fold ``k``'s weights of the other: no fold sees its test drives)."""
    if a is None or b is None:
        return False
    key = lambda c: (c.folds, c.by, root_of(c.root).resolve(), c.split, c.groups)  # noqa: E731
    return key(a) == key(b)


def source_config(src: Source, where: str, directory: Path, seen: tuple[str, ...]) -> NetConfig | None:
    """The config the weights of ``src`` were trained with (checked against the run's; None: a
    ``git:`` source without the history, see :func:`history_available`)."""
    if src.kind == "bundle":
        b = repo_path(src.name)
        if not (b / "model.json").is_file():
            raise ExperimentError(f"{where}: {b} is no bundle (no model.json)")
        return load_config(json.loads((b / "model.json").read_text())["config"], f"{b}/model.json config")
    if src.kind == "git":
        if not history_available():
            return None  # checked when it runs (restore_bundle)
        return load_config(git_model_json(src.name)["config"], f"git:{src.name} model.json config")
    if src.name in seen:
        raise ExperimentError(f"{where}: experiment:{src.name} comes back to this experiment")
    other = load_experiment(src.name, directory, seen)
    return load_config(config_name(other, directory, seen))


def source_check(exp: Experiment, key: str, text: str, directory: Path, seen: tuple[str, ...],
                 weights: bool) -> None:
    """``init`` / ``rpn`` names weights that exist (``weights``: the torch files, not only the
    bundle) and that this experiment's config takes."""
    w = f"{exp.name or 'experiment'}.{key}"
    src = Source.of(text)
    if src.kind == "bundle":
        b = repo_path(src.name)
        if not (b / "model.json").is_file():
            raise ExperimentError(f"{w}: {b} is no bundle (no model.json)")
        if weights and not all((b / "torch" / f).is_file() for f in ("rpn.pt", "rcnn.pt")):
            raise ExperimentError(f"{w}: {b}/torch/ lacks rpn.pt or rcnn.pt (the weights the stages start from)")
    elif src.kind == "git":
        if not history_available():
            pass  # checked when it runs (restore_bundle): NO_HISTORY
        elif removed_rev(src.name) is None:
            raise ExperimentError(f"{w}: git:{src.name}: no models/{src.name} in the git history")
        if weights and not all(git_has(src.name, f"torch/{f}") for f in ("rpn.pt", "rcnn.pt")):
            raise ExperimentError(f"{w}: git:{src.name} has no torch/rpn.pt and rcnn.pt in the history")
    else:
        if src.name == exp.name or src.name in seen:
            raise ExperimentError(f"{w}: experiment:{src.name} comes back to this experiment")
        other = load_experiment(src.name, directory, (*seen, exp.name))
        if len(variants(other)) > 1:
            raise ExperimentError(f"{w}: experiment:{src.name} has several variants: no one final weights")
        if other.cv is not None and not same_folds(other.cv, exp.cv):
            raise ExperimentError(f"{w}: experiment:{src.name} has folds: only an experiment with the same cv "
                                  "(folds, by, root, split, groups) starts from its weights, fold by fold")
        if not (other.stages or other.rpn or other.init):
            raise ExperimentError(f"{w}: experiment:{src.name} makes no weights")
    if exp.stages or exp.rpn:
        run_cfg = load_config(config_name(exp, directory, seen))
        theirs = source_config(src, w, directory, (*seen, exp.name))
        if theirs is None:
            return
        bad = network_diff(run_cfg, theirs, RPN_KEYS if key == "rpn" else None)
        if bad:
            raise ExperimentError(
                f"{w}: {text}'s weights were trained with config {theirs.name!r}, but this experiment's config "
                f"is {run_cfg.name!r}, whose network differs: {describe_diff(bad)}")


def config_name(exp: Experiment, directory: Path = EXPERIMENTS_DIR, seen: tuple[str, ...] = ()) -> str:
    """The network config: ``config``, else the init's config name."""
    if exp.config is not None:
        return exp.config
    if exp.init is None:
        raise ExperimentError(f"{exp.name}.config: give a config (or an init to take it from)")
    cfg = source_config(Source.of(exp.init), f"{exp.name}.init", directory, (*seen, exp.name))
    if cfg is None:
        raise ExperimentError(f"{exp.name}.config: the config of init {exp.init} {NO_HISTORY}; or give 'config'")
    return cfg.name


def variants(exp: Experiment) -> list[tuple[str, int | None]]:
    """``(loss, epoch)`` of each set of final weights: each loss, at each ``eval_epochs`` epoch
    (None: the end)."""
    return [(loss, e) for loss in exp.losses for e in (exp.eval_epochs or (None,))]


def variant_tag(exp: Experiment, loss: str, epoch: int | None) -> str:
    """A variant's part of step and directory names ("" for an experiment of one variant)."""
    parts = ([loss] if len(exp.losses) > 1 else []) + ([f"e{epoch}"] if epoch is not None else [])
    return "-".join(parts)


# ----------------------------------------------------------------------------- loading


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


def load_experiment(name: str, directory: Path = EXPERIMENTS_DIR, seen: tuple[str, ...] = ()) -> Experiment:
    """The experiment ``directory/NAME.json`` (or ``.toml``), parsed and validated (with the
    experiments its weights come from)."""
    path = experiment_file(name, directory)
    try:
        raw = read_raw(path)
    except (json.JSONDecodeError, ValueError) as e:
        raise ExperimentError(f"{path}: {e}") from None
    exp = dataclasses.replace(from_dict(Experiment, raw, name), name=name)
    validate(exp, directory, seen)
    return exp


# ----------------------------------------------------------------------------- validation


def _is_val_root(root: Path) -> bool:
    r = root.resolve()
    return any(r == v.resolve() for v in VAL_ROOTS)


def groups_path(c: CV) -> Path:
    return repo_path(c.groups) if c.groups else root_of(c.root) / "drives.tsv"


def _check_root(text: str, split: str, where: str, training: bool) -> None:
    """A root that exists (or a dataset that is made when missing) with the split."""
    root, ds = dataset_of(text, f"{where}.root")
    if training and _is_val_root(root):
        raise ExperimentError(f"{where}.root: {text} holds val frames: never train on them")
    if not root.is_dir():
        if ds is None:
            raise ExperimentError(f"{where}.root: no directory {root}")
        if ds.synth is None:
            raise ExperimentError(f"{where}.root: dataset {text} is missing at {root} ({ds.description})")
        if ds.synth.layouts and not repo_path(ds.synth.layouts).is_dir():
            raise ExperimentError(f"{where}.root: dataset {text} needs its layouts {repo_path(ds.synth.layouts)}")
        if not ("/" in split or split.endswith(".txt") or split in ("train", "val", "trainval")):
            raise ExperimentError(f"{where}.split: {split!r}: cu synth writes train, val and trainval only")
    elif not Path(KittiRoot(root).resolve_split(split_ref(split))).is_file():
        raise ExperimentError(f"{where}.split: no split {split!r} of {root}")


def validate(exp: Experiment, directory: Path = EXPERIMENTS_DIR, seen: tuple[str, ...] = ()) -> None:
    """Errors that would otherwise surface hours into a run (each names its key)."""
    w = exp.name or "experiment"
    for loss in exp.losses:
        if loss not in STAGE2_LOSSES:
            raise ExperimentError(f"{w}.loss: {loss!r} is none of {', '.join(STAGE2_LOSSES)}")
    if not exp.losses or len(set(exp.losses)) != len(exp.losses):
        raise ExperimentError(f"{w}.loss: name each loss once")
    kinds = [s.stage for s in exp.stages]
    if len(exp.losses) > 1 and kinds != ["rcnn"]:
        raise ExperimentError(f"{w}.loss: several losses are trained side by side by one rcnn stage, the only stage")
    if not exp.classes:
        raise ExperimentError(f"{w}.classes: name at least one class")
    for i, s in enumerate(exp.stages):
        if s.stage not in ("rpn", "rcnn"):
            raise ExperimentError(f"{w}.stages[{i}].stage: {s.stage!r}: expected 'rpn' or 'rcnn'")
        if s.epochs < 1 or not s.lr >= 0 or (s.batch_size is not None and s.batch_size < 1):
            raise ExperimentError(f"{w}.stages[{i}]: epochs >= 1, lr >= 0 and batch_size >= 1 (or null)")
    if "rpn" in kinds and "rcnn" in kinds and kinds.index("rcnn") < max(i for i, k in enumerate(kinds) if k == "rpn"):
        raise ExperimentError(f"{w}.stages: every rpn stage comes before the rcnn stages (the RCNN trains on a frozen RPN)")
    if exp.eval_epochs:
        if not exp.stages or any(not 1 <= e <= exp.stages[-1].epochs for e in exp.eval_epochs):
            raise ExperimentError(f"{w}.eval_epochs: epochs of the last stage (1..its epochs)")
        if len(set(exp.eval_epochs)) != len(exp.eval_epochs):
            raise ExperimentError(f"{w}.eval_epochs: name each epoch once")
    if exp.stages and not exp.data:
        raise ExperimentError(f"{w}.data: stages need training data")
    if not exp.stages and exp.init is None:
        raise ExperimentError(f"{w}: without stages, 'init' is the bundle that detects")
    if exp.rpn is not None and "rpn" in kinds:
        raise ExperimentError(f"{w}.rpn: an rpn stage trains the RPN; 'rpn' names a frozen one for rcnn stages")
    for i, d in enumerate(exp.data):
        if d.repeat < 1 or (d.first is not None and d.first < 1):
            raise ExperimentError(f"{w}.data[{i}]: repeat >= 1, first >= 1 (or null)")
        _check_root(d.root, d.split, f"{w}.data[{i}]", training=True)
        if ":" in str(root_of(d.root)) or ":" in d.split:
            raise ExperimentError(f"{w}.data[{i}]: ':' in a root or split cannot go into --mix ROOT:SPLIT:REPEAT")
    a = exp.aug
    if a.gt_db is not None:
        _check_root(*gt_db_parts(a.gt_db), f"{w}.aug.gt_db", training=True)
    if not all(0 <= v <= 1 for v in (a.object_dropout, a.point_dropout, *a.beam_dropout)) or a.gt_target < 0:
        raise ExperimentError(f"{w}.aug: dropouts and beam_dropout in [0, 1], gt_target >= 0")
    if exp.stages and exp.stages[0].bn_stats and exp.init is None:
        raise ExperimentError(f"{w}.stages[0].bn_stats: re-estimates the statistics of the init's weights: give 'init'")
    if exp.stages and kinds[0] == "rcnn" and exp.init is None and exp.rpn is None:
        raise ExperimentError(f"{w}.stages: an rcnn stage without an rpn stage needs 'init' or 'rpn' (its frozen RPN)")
    if exp.stages and "rcnn" not in kinds and exp.init is None:
        raise ExperimentError(f"{w}.init: an rpn-only experiment takes its RCNN from the init")
    if exp.rpn is not None and exp.init is None and not exp.stages:
        raise ExperimentError(f"{w}.init: the RCNN that goes with 'rpn' in the bundle")
    try:
        config_path(config_name(exp, directory, seen))
    except FileNotFoundError as e:
        raise ExperimentError(f"{w}.config: {e}") from None
    except ConfigError as e:
        raise ExperimentError(f"{w}.init: {e}") from None
    if exp.init is not None:
        source_check(exp, "init", exp.init, directory, seen, weights=bool(exp.stages) or exp.rpn is not None)
    if exp.rpn is not None:
        source_check(exp, "rpn", exp.rpn, directory, seen, weights=True)
    if exp.cv is not None:
        c = exp.cv
        if c.by != "drive":
            raise ExperimentError(f"{w}.cv.by: {c.by!r}: only 'drive' (the groups file's second column)")
        if c.folds < 2:
            raise ExperimentError(f"{w}.cv.folds: at least 2")
        if c.bootstrap < 0:
            raise ExperimentError(f"{w}.cv.bootstrap: >= 0")
        cv_root = root_of(c.root).resolve()
        if not groups_path(c).is_file():
            raise ExperimentError(f"{w}.cv.groups: no file {groups_path(c)}")
        if exp.stages and not any(root_of(d.root).resolve() == cv_root for d in exp.data):
            raise ExperimentError(f"{w}.data: no entry has cv.root {c.root}: the folds' frames would not be trained on")
        if any(d.first is not None and root_of(d.root).resolve() == cv_root for d in exp.data):
            raise ExperimentError(f"{w}.data: the cv.root entry trains on its fold's frames: no 'first' there")
        if exp.eval is not None:
            raise ExperimentError(f"{w}: 'eval' and 'cv' exclude each other (cv evaluates the pooled folds)")
        if c.in_sample and exp.stages:
            raise ExperimentError(f"{w}.cv.in_sample: only for an experiment without stages (its folds are out-of-fold)")
        if exp.name and exp.name in c.compare:
            raise ExperimentError(f"{w}.cv.compare: an experiment is not compared with itself")
        if c.compare and len(variants(exp)) > 1:
            raise ExperimentError(f"{w}.cv.compare: only for an experiment of one variant (one loss, no eval_epochs)")
    names = [eval_set_name(e) for e in exp.eval_sets]
    if len(set(names)) != len(names):
        raise ExperimentError(f"{w}.eval: two sets are named {sorted(n for n in names if names.count(n) > 1)[0]!r}: give 'name'")
    for i, e in enumerate(exp.eval_sets):
        if e.first is not None and e.first < 1:
            raise ExperimentError(f"{w}.eval[{i}].first: >= 1 (or null)")
        _check_root(e.root, e.split, f"{w}.eval[{i}]", training=False)
