"""Experiments as data: ``python -m cumodels.experiment run|status|list|check|synval [NAME]``, ``compare A B``, ``table [--write FILE]``.

An experiment is a file ``models/experiments/NAME.json`` (or ``.toml``) of the keys of
:class:`Experiment` (:mod:`cumodels.experiment_spec`: the schema, the sources of weights and
data, the validation; unknown keys are refused, with the known ones named)::

    {"description": "...", "init": "models/lite8k-long", "config": "lite8k", "loss": "corner-laplace",
     "seed": 25,
     "data": [{"root": "../shared/kitti-real-train", "split": "train", "repeat": 10}],
     "stages": [{"stage": "rcnn", "epochs": 3, "lr": 2e-4}],
     "aug": {"gt_db": null, "gt_target": 0, "object_dropout": 0.0, "beam_dropout": [0, 0], "point_dropout": 0.0},
     "cv": {"folds": 4, "by": "drive", "root": "../shared/kitti-real-train", "bootstrap": 1000},
     "train": {"threads": 1, "workers": 1, "ckpt_every": 100, "ckpt_minutes": 10}}

Relative paths are relative to the repository root. ``init`` names the weights the stages start
from: a bundle (``model.json``, ``rpn.onnx``, ``rcnn.onnx``, ``torch/{rpn,rcnn}.pt``),
``git:NAME`` (a bundle once committed as ``models/NAME``, restored from the git history) or
``experiment:NAME`` (another experiment's final weights); an experiment without stages detects
with the init bundle itself (a baseline). ``rpn`` names where the frozen RPN of the rcnn stages
and of the exported bundle comes from, when not from ``init`` (the same three forms; with no
stages, the bundle is the init's RCNN on that RPN). ``stages`` run in order, each ``python -m
cumodels.train`` (``rpn`` or ``rcnn``; each stage starts from the last weights of its network,
the RCNN on the last RPN, frozen). ``data`` roots and splits: a split of the root, or an id-list
file; ``first`` keeps a split's first N ids; a root ``dataset:NAME`` is an entry of
``models/datasets.json``, and a synthetic one is made with ``cu synth`` when it is missing (its
flags in the entry). ``aug``: the real-scan augmentation of ``cumodels.realaug``.
``train.save_epochs`` keeps the weights after every epoch (``RUN/trainI-STAGE/epochs/``).

Variants: ``loss`` a list trains those stage-2 losses side by side (one rcnn stage:
``cumodels.train --loss a,b``, the same batches, ROIs and initial weights); ``eval_epochs`` also
evaluates the last stage's weights after those epochs. Each (loss, epoch) is exported, detected
and evaluated on its own (steps and directories suffixed ``-LOSS-eN``), one result line each.

``cv``: the frames of ``cv.root``'s split are put in ``folds`` folds by drive (the
``cv.groups`` file, default ``ROOT/drives.tsv``: ``<id> TAB <drive>``; :func:`assign_folds`); for
each fold the stages train on the other folds' frames (the ``data`` entry whose root is
``cv.root`` gets the fold's training split, and so does an ``aug.gt_db`` of that root), the result
is exported (``cumodels.export``) and ``cu detect`` writes its detections of the held-out frames
into one pooled out-of-fold directory, which ``cu eval --pred`` evaluates over all the frames at
the end (with ``--bootstrap N --groups FILE`` where ``cu eval`` has them; ``cv.compare``: another
experiment's pooled detections against these, the paired bootstrap of ``cu eval --compare``).
Without ``cv``, ``eval`` (one set or a list: ``root``, ``split``, ``first``, ``name``) detects
and evaluates each set the same way (several sets: steps suffixed with the set's name).

The run directory is ``$CU_RUNS/NAME`` (default ``~/.cache/cu/runs/NAME``): ``experiment.json``
(the experiment as it was started; a file changed but for its description is refused), ``steps/<step>.json`` (a finished
step), ``steps/<step>.lock`` (a step being run), each step's work under its name. ``run NAME``
makes the missing synthetic datasets, skips finished steps and resumes the unfinished one
(training with ``--resume``, mid-epoch); two ``run NAME`` at once take different steps (another
fold), and each evaluation waits for its detections. Each evaluation appends one JSON line to
``models/results.jsonl`` (:mod:`cumodels.results`, which renders the README's table).
``synval NAME`` (:meth:`Runner.synval_plan`) detects the first 500 synthetic val frames with fold
0's bundle of a finished run, one frame at a time, and appends their AP and ``cu detect``'s
ms/scan: the table's synthetic-val and ms/scan columns.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from . import experiment_spec
from .config import load_config
from .experiment_spec import (  # noqa: F401  (the schema is part of this module's interface)
    CV,
    DATASETS,
    EXPERIMENTS_DIR,
    VAL_ROOTS,
    Aug,
    DataSet,
    Dataset,
    EvalSet,
    Experiment,
    ExperimentError,
    Source,
    Stage,
    Synth,
    TrainOpts,
    config_name,
    dataset_of,
    eval_set_name,
    experiment_file,
    from_dict,
    groups_path,
    gt_db_parts,
    load_experiment,
    read_raw,
    repo_path,
    restore_bundle,
    root_label,
    root_of,
    split_ref,
    validate,
    variant_tag,
    variants,
)
from .folds import assign_folds, count_cars, read_groups  # noqa: F401  (part of this module's interface)
from .layout import KittiRoot
from .provenance import REPO, portable_meta, portable_path
from .runpack import STATE_DIR, StateError, pack, pack_path, read_manifest, restore  # noqa: F401
from .results import RESULTS, TABLE_BEGIN, TABLE_END, read_results, results_table, write_table  # noqa: F401
from .runproc import StepLock, cu_eval_has, default_cu, git_head, make_dataset, need_cu, run_logged, runs_dir  # noqa: F401
from .schema import SchemaError  # noqa: F401  (raised by the schema; the command line catches it)


# ----------------------------------------------------------------------------- steps


def same_experiment(a: dict, b: dict) -> bool:
    """Whether two versions of an experiment file run the same: equal but for the
    ``description``, which documents the run and changes nothing it computes."""
    def recipe(d: dict) -> dict:
        return {k: v for k, v in d.items() if k != "description"}
    return recipe(a) == recipe(b)


@dataclass
class Step:
    """One resumable unit of a run: done when ``steps/<name>.json`` exists."""

    name: str
    fn: Callable[["Runner"], dict]  # does the work, returns what the step's record keeps
    after: tuple[str, ...] = ()


# ``synval NAME``'s default set: the first 500 synthetic val frames (``ImageSets/val500.txt``)
SYNTHETIC_VAL = EvalSet(root="dataset:synth-kitti", split="val", first=500, name="synthetic-val500")


class Runner:
    """The run directory of one experiment and its steps."""

    def __init__(self, exp: Experiment, runs: Path, results: Path = RESULTS, cu: Path | None = None,
                 python: str = sys.executable, experiments: Path = EXPERIMENTS_DIR, state: Path = STATE_DIR):
        self.exp, self.dir, self.results, self.python = exp, runs / exp.name, results, python
        self.cu = cu or default_cu()
        self.experiments = experiments
        self.state = state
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
            if not same_experiment(old, raw):
                keys = sorted(k for k in set(old) | set(raw) if old.get(k) != raw.get(k))
                raise ExperimentError(
                    f"{self.dir} was started with another version of experiment {self.exp.name!r} (keys "
                    f"{', '.join(keys)} differ): give the new version a new name, or remove {self.dir} to start over")
        else:
            self._write_json(p, raw)

    def restore_if_packed(self) -> bool:
        """Restores the committed pack (:mod:`cumodels.runpack`, ``STATE/NAME.tar.gz``) when the
        run directory is missing; True when it did. A pack of another version of the
        experiment is refused, naming both files."""
        src = pack_path(self.exp.name, self.state)
        if self.dir.exists() or not src.is_file():
            return False
        _, raw = read_manifest(src)
        now = read_raw(experiment_file(self.exp.name, self.experiments))
        if not same_experiment(raw, now):
            keys = sorted(k for k in set(raw) | set(now) if raw.get(k) != now.get(k))
            raise ExperimentError(f"{src} is a run of another version of experiment {self.exp.name!r} (keys "
                                  f"{', '.join(keys)} differ): run the experiment instead, or pack it again")
        print(f"experiment {self.exp.name}: restoring {portable_path(src)} into {self.dir} (its bundles exported "
              "again from the packed weights)", file=sys.stderr, flush=True)
        env = {**self._env(), "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS", "1")}
        restore(src, self.dir, self.python, env)
        return True

    def pack(self, out: Path | None = None) -> dict:
        """Writes this finished run's pack (default ``STATE/NAME.tar.gz``); its manifest."""
        return pack(self.dir, out or pack_path(self.exp.name, self.state), self.exp.name, git_head())

    # -- paths

    def step_dir(self, step: str) -> Path:
        return self.dir / step

    def _set_tag(self, e: EvalSet | None) -> str:
        return eval_set_name(e) if e is not None and len(self.exp.eval_sets) > 1 else ""

    def det_dir(self, tag: str = "", e: EvalSet | None = None) -> Path:
        """Where a variant's detections of an evaluation set go (pooled over the folds)."""
        return self.dir / ("oof" + _suffix(tag, self._set_tag(e)))

    @property
    def pooled(self) -> Path:
        return self.det_dir()

    def fold_split(self, k: int | None, part: str) -> Path:
        return self.dir / "splits" / f"fold{k}-{part}.txt"

    def split_of(self, root: Path, label: str, split: str, first: int | None) -> str:
        """A split as the commands take it; ``first``: a list of its first N ids in ``RUN/splits/``."""
        ref = split_ref(split)
        if first is None:
            return ref
        ids = KittiRoot(root).read_split(ref)[:first]
        p = self.dir / "splits" / f"{label}-{Path(split).stem}-first{first}.txt"
        text = "".join(i + "\n" for i in ids)
        if not p.exists() or p.read_text() != text:
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(text)
        return str(p)

    # -- sources of weights and data

    def weights(self, text: str, k: int | None = None) -> Path:
        """The directory of ``rpn.pt`` and ``rcnn.pt`` that ``init`` / ``rpn`` names (for fold
        ``k``: an ``experiment:`` source with the same folds gives its fold ``k``'s weights)."""
        src = Source.of(text)
        if src.kind == "bundle":
            return repo_path(src.name) / "torch"
        if src.kind == "git":
            return restore_bundle(src.name) / "torch"
        return self._other(src.name).final_weights(k)

    def source_bundle(self, text: str, k: int | None = None) -> Path:
        """The bundle that ``init`` / ``rpn`` names (of fold ``k``, as :meth:`weights`)."""
        src = Source.of(text)
        if src.kind == "bundle":
            return repo_path(src.name)
        if src.kind == "git":
            return restore_bundle(src.name)
        return self._other(src.name).final_bundle(k)

    def _other(self, name: str) -> "Runner":
        other = Runner(load_experiment(name, self.experiments), self.dir.parent, self.results, self.cu, self.python,
                       self.experiments, self.state)
        other.restore_if_packed()
        return other

    def _made(self) -> bool:
        return bool(self.exp.stages or self.exp.rpn)

    def _need_done(self, step: str) -> None:
        if not self.record(step):
            raise RuntimeError(f"experiment {self.exp.name} has not finished its {step} step (no "
                               f"{self.steps_dir}/{step}.json): python -m cumodels.experiment run {self.exp.name}")
        raw = read_raw(experiment_file(self.exp.name, self.experiments))
        if not same_experiment(json.loads((self.dir / "experiment.json").read_text()), raw):
            raise RuntimeError(f"{self.dir} was run from another version of experiment {self.exp.name}")

    def _export_of(self, k: int | None) -> str:
        """The export step whose weights this experiment hands on: fold ``k``'s of a
        cross-validation (fold-wise chaining: the folds are checked to be the same), else the one."""
        if self.exp.cv is None:
            return "export"
        if k is None:
            raise RuntimeError(f"experiment {self.exp.name} has folds: only an experiment with the same folds "
                               "starts from its weights, fold by fold")
        return f"{_fold_tag(k)}export"

    def final_weights(self, k: int | None = None) -> Path:
        """This (finished) experiment's final weights: its export step's source directory (of
        fold ``k``, for a cross-validation)."""
        if not self._made():
            return self.weights(self.exp.init, k)  # type: ignore[arg-type]
        self._need_done(self._export_of(k))
        return self.step_dir(self._export_of(k)) / "src"

    def final_bundle(self, k: int | None = None) -> Path:
        if not self._made():
            return self.source_bundle(self.exp.init, k)  # type: ignore[arg-type]
        self._need_done(self._export_of(k))
        return self.step_dir(self._export_of(k)) / "bundle"

    def datasets(self) -> list[tuple[str, Path, Dataset]]:
        """``(dataset:NAME, root, entry)`` of every named dataset this experiment reads."""
        exp = self.exp
        texts = [d.root for d in exp.data] + [e.root for e in exp.eval_sets] + ([exp.cv.root] if exp.cv else [])
        if exp.aug.gt_db:
            texts.append(gt_db_parts(exp.aug.gt_db)[0])
        out: dict[str, tuple[str, Path, Dataset]] = {}
        for t in texts:
            root, ds = dataset_of(t, t)
            if ds is not None:
                out.setdefault(t, (t, root, ds))
        return list(out.values())

    def prepare_data(self) -> None:
        """Makes the synthetic datasets that are missing, and refuses one that holds only part
        of its frames (``cu synth --only``) where this experiment reads more of a split than the
        root lists: it would train or evaluate on fewer frames than the recipe says."""
        for text, root, ds in self.datasets():
            if not root.is_dir() and ds.synth is not None:
                make_dataset(text, root, ds.synth, self.cu)
        for text, root, ds in self.datasets():
            held = partial_frames(root, ds)
            if held is None or ds.synth is None:
                continue
            uses = [(d.split, d.first) for d in self.exp.data if d.root == text]
            uses += [(e.split, e.first) for e in self.exp.eval_sets if e.root == text]
            for split, first in uses:
                listed = len(KittiRoot(root).read_split(split_ref(split)))
                if first is None or first > listed:
                    made = " ".join(ds.synth.argv(Path("cu"), root)[1:])
                    raise RuntimeError(
                        f"{text} ({root}) holds {held} of its {ds.synth.frames} frames (made with `cu synth "
                        f"--only`), and {self.exp.name} reads {'all' if first is None else f'the first {first}'} "
                        f"of its split {split!r}, which lists {listed}: complete it (`cu {made} --overwrite`) "
                        "or remove the root to have it made")

    # -- plan

    def plan(self) -> list[Step]:
        exp = self.exp
        steps: list[Step] = []
        folds = range(exp.cv.folds) if exp.cv else [None]
        if exp.cv:
            steps.append(Step("folds", lambda r: r.write_folds()))
        sets: list[EvalSet | None] = [None] if exp.cv else list(exp.eval_sets)
        for k in folds:
            prev = ("folds",) if exp.cv else ()
            last_kind: dict[str, str] = {}
            for i, s in enumerate(exp.stages):
                name = f"{_fold_tag(k)}train{i}-{s.stage}"
                steps.append(Step(name, _bind(Runner.train_step, k, i, dict(last_kind)), prev))
                last_kind[s.stage] = name
                prev = (name,)
            for loss, ep in variants(exp):
                tag, after = variant_tag(exp, loss, ep), prev
                if self._made():
                    name = f"{_fold_tag(k)}export{_suffix(tag)}"
                    steps.append(Step(name, _bind(Runner.export_step, k, dict(last_kind), loss, ep), prev))
                    after = (name,)
                for e in sets:
                    name = f"{_fold_tag(k)}detect{_suffix(tag, self._set_tag(e))}"
                    steps.append(Step(name, _bind(Runner.detect_step, k, tag, e), after))
        for loss, ep in variants(exp):
            tag = variant_tag(exp, loss, ep)
            for e in sets:
                sfx = _suffix(tag, self._set_tag(e))
                steps.append(Step(f"eval{sfx}", _bind(Runner.eval_step, tag, e, loss, ep),
                                  tuple(f"{_fold_tag(k)}detect{sfx}" for k in folds)))
        return steps

    # -- folds

    def write_folds(self) -> dict:
        c = self.exp.cv
        assert c is not None
        root = root_of(c.root)
        ids = KittiRoot(root).read_split(split_ref(c.split))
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

    # -- training

    def train_argv(self, k: int | None, i: int, last: dict[str, str]) -> list[str]:
        """The ``cumodels.train`` command of stage ``i`` (of fold ``k``)."""
        exp, s, t = self.exp, self.exp.stages[i], self.exp.train
        out = self.step_dir(f"{_fold_tag(k)}train{i}-{s.stage}")
        cv_root = root_of(exp.cv.root).resolve() if exp.cv else None
        sets = []
        for d in exp.data:
            root = root_of(d.root)
            if cv_root is not None and root.resolve() == cv_root:
                split = str(self.fold_split(k, "train"))
            else:
                split = self.split_of(root, root_label(d.root), d.split, d.first)
            sets.append((str(root), split, d.repeat))
        argv = [self.python, "-m", "cumodels.train", "--config", config_name(exp, self.experiments),
                "--loss", ",".join(exp.losses), "--stage", s.stage, "--out", str(out), "--data", sets[0][0],
                "--train-split", sets[0][1], "--data-repeat", str(sets[0][2]), "--lr", repr(float(s.lr)),
                "--epochs", str(s.epochs), "--seed", str(exp.seed), "--threads", str(t.threads),
                "--workers", str(t.workers), "--log-every", str(t.log_every), "--ckpt-every", str(t.ckpt_every),
                "--ckpt-minutes", repr(float(t.ckpt_minutes)), "--resume", "--no-val"]
        for r, sp, rep in sets[1:]:
            argv += ["--mix", f"{r}:{sp}:{rep}"]
        init = self.step_dir(last[s.stage]) if s.stage in last else (self.weights(exp.init, k) if exp.init else None)
        if init is not None:
            argv += ["--init", str(init)]
        if s.stage == "rcnn":
            if "rpn" in last:
                rpn = self.step_dir(last["rpn"]) / "rpn.pt"
            else:
                rpn = self.weights(exp.rpn or exp.init, k) / "rpn.pt"  # type: ignore[arg-type]
            argv += ["--rpn", str(rpn)]
        if s.batch_size:
            argv += ["--batch-size", str(s.batch_size)]
        if s.bn_stats:
            argv += ["--bn-stats"]
        if t.save_epochs or (exp.eval_epochs and i == len(exp.stages) - 1):
            argv += ["--save-epochs"]
        if t.max_frames:
            argv += ["--max-frames", str(t.max_frames)]
        if t.device:
            argv += ["--device", t.device]
        if t.fast:
            argv += ["--fast"]
        a = exp.aug
        if a.gt_db:
            root_text, split = gt_db_parts(a.gt_db)
            root = root_of(root_text)
            split = split_ref(split)
            if cv_root is not None and root.resolve() == cv_root:
                split = str(self.fold_split(k, "train"))  # no held-out car is pasted into training
            argv += ["--gt-db", f"{root}:{split}", "--gt-target", str(a.gt_target)]
        if a.object_dropout:
            argv += ["--object-dropout", repr(float(a.object_dropout))]
        if any(a.beam_dropout):
            argv += ["--beam-dropout", f"{float(a.beam_dropout[0])!r}:{float(a.beam_dropout[1])!r}"]
        if a.point_dropout:
            argv += ["--point-dropout", repr(float(a.point_dropout))]
        if a.aug_sets != "all":
            argv += ["--aug-sets", a.aug_sets]
        return argv

    def _env(self) -> dict:
        t = self.exp.train
        return {**os.environ, "OMP_NUM_THREADS": str(t.threads), "OPENBLAS_NUM_THREADS": str(t.threads),
                "PYTHONPATH": os.pathsep.join([str(REPO / "models" / "src"), os.environ.get("PYTHONPATH", "")])}

    def train_step(self, k: int | None, i: int, last: dict[str, str]) -> dict:
        s = self.exp.stages[i]
        out = self.step_dir(f"{_fold_tag(k)}train{i}-{s.stage}")
        out.mkdir(parents=True, exist_ok=True)
        argv = self.train_argv(k, i, last)
        t0 = time.time()
        run_logged(argv, out / "train.out", env=self._env(), cwd=REPO / "models")
        losses = self.exp.losses
        dirs = [out / loss for loss in losses] if len(losses) > 1 else [out]  # several: OUT/<loss>/
        if not all((d / f"{s.stage}.pt").exists() for d in dirs):
            raise RuntimeError(f"{out}: cumodels.train ended without {s.stage}.pt (stopped?): run again to resume")
        epochs = [json.loads(l) for l in (dirs[0] / "log.jsonl").read_text().splitlines() if '"event": "epoch"' in l]
        return {"seconds": round(time.time() - t0, 1), "out": portable_path(out),
                "epoch_seconds": [e.get("seconds") for e in epochs if e.get("stage") == s.stage],
                "command": " ".join(argv[1:])}

    def export_step(self, k: int | None, last: dict[str, str], loss: str | None = None,
                    epoch: int | None = None) -> dict:
        """A bundle of the last RPN and RCNN (the init's, or ``rpn``'s, where a network was not
        trained); ``loss`` / ``epoch``: the variant's weights."""
        exp = self.exp
        loss = loss or exp.losses[0]
        d = self.step_dir(f"{_fold_tag(k)}export{_suffix(variant_tag(exp, loss, epoch))}")
        src = d / "src"
        src.mkdir(parents=True, exist_ok=True)
        last_stage = exp.stages[-1].stage if exp.stages else None

        def stage_dir(st: str) -> Path:
            base = self.step_dir(last[st])
            return base / loss if st == "rcnn" and len(exp.losses) > 1 else base

        for net in ("rpn", "rcnn"):
            if net in last:
                at_epoch = epoch is not None and net == last_stage
                w = stage_dir(net) / (f"epochs/{net}-e{epoch}.pt" if at_epoch else f"{net}.pt")
            elif net == "rpn" and "rcnn" in last:
                w = stage_dir("rcnn") / "rpn.pt"  # the RCNN stage copied its frozen RPN
            elif net == "rpn" and exp.rpn:
                w = self.weights(exp.rpn, k) / "rpn.pt"
            else:
                w = self.weights(exp.init, k) / f"{net}.pt"  # type: ignore[arg-type]
            shutil.copyfile(w, src / f"{net}.pt")
        if last_stage is not None:
            final = stage_dir(last_stage)
            shutil.copyfile(final / "config.json", src / "config.json")
            meta = json.loads((final / "meta.json").read_text())
        else:  # no stages: the init's RCNN on the RPN of 'rpn'
            cfg = load_config(config_name(exp, self.experiments))
            (src / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
            meta = {"config": cfg.name, "composed": {"rpn": exp.rpn, "rcnn": exp.init}}
        if "rcnn" not in last:  # the RCNN, and what its scales mean, are the init's
            meta["loss"] = json.loads((self.source_bundle(exp.init, k) / "model.json").read_text()).get("loss")  # type: ignore[arg-type]
        if epoch is not None:
            meta["epoch"] = epoch
        (src / "meta.json").write_text(json.dumps(meta, indent=2))
        bundle = d / "bundle"
        env = {**self._env(), "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS", "1")}
        run_logged([self.python, "-m", "cumodels.export", str(src), "--out", str(bundle)], d / "export.out",
                   env=env, cwd=REPO / "models")
        return {"bundle": portable_path(bundle)}

    def bundle(self, k: int | None, tag: str = "") -> Path:
        if self._made():
            return self.step_dir(f"{_fold_tag(k)}export{_suffix(tag)}") / "bundle"
        return self.source_bundle(self.exp.init, k)  # type: ignore[arg-type]

    # -- detection and evaluation

    def eval_set(self, e: EvalSet | None = None) -> tuple[Path, Path]:
        """The evaluated root and its id list: all the cv frames, or set ``e``'s split (default
        the first ``eval`` set; ``synval`` gives its own set to a cv experiment too)."""
        if self.exp.cv and e is None:
            return root_of(self.exp.cv.root), self.dir / "splits" / "all.txt"
        e = e or self.exp.eval_sets[0]
        root = root_of(e.root)
        return root, KittiRoot(root).resolve_split(self.split_of(root, root_label(e.root), e.split, e.first))

    def detect_step(self, k: int | None, tag: str = "", e: EvalSet | None = None) -> dict:
        root, all_ids = self.eval_set(e)
        ids = KittiRoot(root).read_split(str(self.fold_split(k, "test") if k is not None else all_ids))
        secs = self._detect(root, ids, self.bundle(k, tag), self.det_dir(tag, e), max(1, self.exp.train.threads),
                            self.dir / f"{_fold_tag(k)}detect{_suffix(tag, self._set_tag(e))}.out")
        return {"frames": len(ids), "seconds": round(secs, 1), "bundle": portable_path(self.bundle(k, tag))}

    def _detect(self, root: Path, ids: list[str], bundle: Path, out: Path, jobs: int, log: Path) -> float:
        """``cu detect`` of ``ids``' scans of ``root`` into ``out`` (``jobs`` frames at a time);
        its wall seconds. Fails when a frame has no result."""
        need_cu(self.cu)
        out.mkdir(parents=True, exist_ok=True)
        t0 = time.time()
        run_logged([str(self.cu), "detect", *[str(KittiRoot(root).velodyne(i)) for i in ids], "--model", str(bundle),
                    "--out", str(out), "--jobs", str(jobs), "-q"], log)
        secs = time.time() - t0
        missing = [i for i in ids if not (out / f"{i}.txt").exists()]
        if missing:
            raise RuntimeError(f"cu detect wrote no result for {len(missing)} frames, e.g. {missing[:3]}")
        return secs

    def eval_step(self, tag: str = "", e: EvalSet | None = None, loss: str | None = None,
                  epoch: int | None = None) -> dict:
        root, ids = self.eval_set(e)
        need_cu(self.cu)
        sfx = _suffix(tag, self._set_tag(e))
        report_p = self.dir / f"eval{sfx}.json"
        argv = [str(self.cu), "eval", "--data", str(root), "--split", str(ids), "--pred", str(self.det_dir(tag, e)),
                "--classes", ",".join(self.exp.classes), "--json", str(report_p), "-q"]
        boot = None
        if self.exp.cv and self.exp.cv.bootstrap:
            if cu_eval_has(self.cu, "--bootstrap") and cu_eval_has(self.cu, "--groups"):
                boot = self.exp.cv.bootstrap
                argv += ["--bootstrap", str(boot), "--groups", str(self.dir / "splits" / "groups.tsv")]
            else:
                print("experiment: this cu eval has no --bootstrap/--groups: evaluating without", file=sys.stderr)
        run_logged(argv, self.dir / f"eval{sfx}.out")
        report = json.loads(report_p.read_text())
        line = self.result_line(report, boot, e)
        if tag:
            line["variant"] = {"loss": loss if len(self.exp.losses) > 1 else None, "epoch": epoch}
        if self._set_tag(e):
            line["eval_set"] = self._set_tag(e)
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

    def result_line(self, report: dict, bootstrap: int | None, e: EvalSet | None = None) -> dict:
        exp = self.exp
        e = e or (exp.eval_sets[0] if exp.eval_sets else None)
        raw = json.loads((self.dir / "experiment.json").read_text())
        line = {
            "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "experiment": exp.name,
            "description": exp.description,
            "measure": (f"in-sample (the bundle trained on them), {report.get('frames')} frames of "
                        f"{exp.cv.root}:{exp.cv.split}" if exp.cv and exp.cv.in_sample else
                        f"out-of-fold, {exp.cv.folds} folds by {exp.cv.by}, {report.get('frames')} frames of "
                        f"{exp.cv.root}:{exp.cv.split}" if exp.cv else
                        f"{e.root}:{e.split}" + (f", its first {e.first}" if e and e.first else "")),  # type: ignore[union-attr]
            "init": exp.init, "config": config_name(exp, self.experiments), "loss": exp.loss,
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

    # -- synthetic val of a finished run

    def synval_plan(self, e: EvalSet) -> list[Step]:
        """The steps of ``synval``: fold 0's bundle (a cross-validation's; else the one bundle)
        detected and evaluated on ``e`` (default :data:`SYNTHETIC_VAL`), one frame at a time.

        It measures what a recipe keeps of simulation (the ship rule: the demo runs on synthetic
        scans) and ``cu detect``'s wall time per scan. The result line has ``role``
        ``synthetic-val``: the results table shows it as two columns of the experiment's row."""
        k = 0 if self.exp.cv else None
        tag = eval_set_name(e)
        det = f"{_fold_tag(k)}detect-{tag}"
        return [Step(det, _bind(Runner.synval_detect, k, e)),
                Step(f"eval-{tag}", _bind(Runner.synval_eval, k, e), (det,))]

    def _synval_bundle(self, k: int | None) -> Path:
        vtag = variant_tag(self.exp, *variants(self.exp)[0])
        if self._made():
            self._need_done(f"{_fold_tag(k)}export{_suffix(vtag)}")
        return self.bundle(k, vtag)

    def synval_detect(self, k: int | None, e: EvalSet) -> dict:
        root, split = self.eval_set(e)
        ids = KittiRoot(root).read_split(str(split))
        bundle = self._synval_bundle(k)
        tag = eval_set_name(e)
        load0 = os.getloadavg()[0]
        secs = self._detect(root, ids, bundle, self.dir / f"det-{tag}", 1, self.dir / f"{_fold_tag(k)}detect-{tag}.out")
        return {"frames": len(ids), "seconds": round(secs, 1), "ms_per_scan": round(1000 * secs / max(1, len(ids)), 1),
                "load_average": [round(load0, 2), round(os.getloadavg()[0], 2)], "fold": k,
                "bundle": portable_path(bundle)}

    def synval_eval(self, k: int | None, e: EvalSet) -> dict:
        root, split = self.eval_set(e)
        need_cu(self.cu)
        tag = eval_set_name(e)
        det = self.record(f"{_fold_tag(k)}detect-{tag}") or {}
        report_p = self.dir / f"eval-{tag}.json"
        boot = self.exp.cv.bootstrap if self.exp.cv else 0
        argv = [str(self.cu), "eval", "--data", str(root), "--split", str(split), "--pred", str(self.dir / f"det-{tag}"),
                "--classes", ",".join(self.exp.classes), "--json", str(report_p), "-q"]
        if boot and cu_eval_has(self.cu, "--bootstrap"):
            argv += ["--bootstrap", str(boot)]  # frames resampled: synthetic frames have no drives
        else:
            boot = 0
        run_logged(argv, self.dir / f"eval-{tag}.out")
        report = json.loads(report_p.read_text())
        line = self.result_line(report, boot or None, e)
        who = "fold 0's bundle (trained without fold 0's drives)" if k is not None else "the bundle"
        line.update({"measure": f"{who} on {e.root}:{e.split}" + (f", its first {e.first}" if e.first else ""),
                     "eval_set": tag, "role": "synthetic-val", "ms_per_scan": det.get("ms_per_scan"),
                     "ms_per_scan_how": f"cu detect --jobs 1 over the {det.get('frames')} scans, wall time per "
                                        f"scan (load average {det.get('load_average')})"})
        with open(self.results, "a") as f:
            f.write(json.dumps(line) + "\n")
        return {"eval": portable_path(report_p), "results": portable_path(self.results)}

    def run_synval(self, e: EvalSet) -> None:
        """Runs the ``synval`` steps not yet done (the experiment's own steps must be); makes
        the set's synthetic dataset when it is missing."""
        root, ds = dataset_of(e.root, e.root)
        if ds is not None and ds.synth is not None and not root.is_dir():
            make_dataset(e.root, root, ds.synth, self.cu)
        self.steps_dir.mkdir(parents=True, exist_ok=True)
        if not self.run_steps(self.synval_plan(e), wait=False):
            raise RuntimeError(f"another process holds a synval step of {self.exp.name}")

    # -- running

    def run(self, only_fold: int | None = None, wait: bool = True) -> bool:
        """Runs every step not yet done (of fold ``only_fold`` only, if given); True when all are."""
        steps = self.plan()
        self.prepare_data()
        if only_fold is not None:
            tag = _fold_tag(only_fold)
            steps = [s for s in steps if s.name == "folds" or s.name.startswith(tag)]
        return self.run_steps(steps, wait)

    def run_steps(self, steps: list[Step], wait: bool = True) -> bool:
        """Runs each of ``steps`` not yet done once the steps it comes after are, each under its
        lock (``wait``: while another process holds one, wait for it); True when all are done."""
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
            if not log.exists() and len(self.exp.losses) > 1:
                log = self.step_dir(s.name) / self.exp.losses[0] / "log.jsonl"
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


def partial_frames(root: Path, ds: Dataset) -> int | None:
    """The frames a synthetic dataset's root lists (``ImageSets/trainval.txt``) when fewer than
    the dataset has (a ``cu synth --only`` root); None for a complete or missing root."""
    if ds.synth is None or not (root / "ImageSets" / "trainval.txt").is_file():
        return None
    held = len(KittiRoot(root).read_split("trainval"))
    return held if held < ds.synth.frames else None


def _fold_tag(k: int | None) -> str:
    return f"fold{k}-" if k is not None else ""


def _suffix(*parts: str) -> str:
    return "".join(f"-{p}" for p in parts if p)


def _bind(fn: Callable[..., dict], *args: Any) -> Callable[[Runner], dict]:
    return lambda r: fn(r, *args)


# ----------------------------------------------------------------------------- CLI


def main(argv: list[str] | None = None) -> int:
    """``python -m cumodels.experiment`` (:func:`cumodels.experiment_cli.main`)."""
    from .experiment_cli import main as cli_main

    return cli_main(argv)


if __name__ == "__main__":
    sys.exit(main())
