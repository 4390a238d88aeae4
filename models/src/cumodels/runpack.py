"""A finished run's small state, committed so that a machine with empty caches need not train it
again: ``python -m cumodels.experiment pack NAME`` writes ``models/state/NAME.tar.gz``, and
``restore NAME`` (or ``run NAME``, or another experiment starting from ``experiment:NAME``, or
``python -m cumodels.realcal NAME``, whenever the run directory is missing) puts it back.

What a pack holds, relative to the run directory:

- ``experiment.json``, ``folds.json``, ``splits/``, ``steps/*.json`` (every finished step's
  record), the top-level reports and logs (``eval*.json``, ``compare-*.json``, ``*.out``);
- each export step's ``src/`` (the final ``rpn.pt``, ``rcnn.pt``, ``config.json`` and
  ``meta.json``: the weights an ``experiment:NAME`` init starts from) and ``export.out``;
- each training step's ``log.jsonl``, ``config.json``, ``meta.json`` and ``train.out`` (its
  weights are the export's ``src/``; checkpoints and per-epoch weights are left out);
- the pooled detections of every evaluation set (``oof*/``: the out-of-fold sidecars that
  ``cumodels.realcal`` fits maps on).

Left out, and remade or not needed: the exported bundles (``restore`` exports each ``src/``
again with ``cumodels.export`` and checks that every file has the sha256 the pack recorded, so
the sidecars' bundle digests still hold; a different torch or onnx version that exports other
bytes is an error naming the file), training checkpoints, ``det-*`` (``synval``'s detections;
its result line is in ``models/results.jsonl``) and ``realcal-*`` (rerun ``cumodels.realcal``).

Identical files (the frozen RPN every fold copies) are stored once, as hard links. A pack over
20 MB is refused (no committed file may be larger). The sidecars keep the absolute paths of the
machine that wrote them (``velodyne``, ``model.source``): nothing reads them back.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import tarfile
import time
from pathlib import Path

from .provenance import REPO
from .runproc import StepLock

STATE_DIR = REPO / "models" / "state"
"""Where committed packs are: ``models/state/NAME.tar.gz``."""

MAX_BYTES = 20 * 1024 * 1024
"""The largest pack: no committed file may be over 20 MB."""

MANIFEST = "state.json"


class StateError(RuntimeError):
    """A pack that cannot be written or restored as asked; the message names the file."""


def _keep(rel: str) -> bool:
    """Whether the run directory's file ``rel`` (a POSIX relative path) goes into a pack."""
    parts = rel.split("/")
    top = parts[0]
    if len(parts) == 1:
        return top.endswith(".out") or top in ("experiment.json", "folds.json") or (
            top.endswith(".json") and (top.startswith("eval") or top.startswith("compare-")))
    if top == "splits":
        return True
    if top == "steps":
        return len(parts) == 2 and rel.endswith(".json")
    if top.startswith("oof"):
        return True
    if "export" in top:
        return (len(parts) == 3 and parts[1] == "src") or rel == f"{top}/export.out"
    if "train" in top:  # RUN/STEP/FILE, or RUN/STEP/LOSS/FILE for losses side by side
        return parts[-1] in ("log.jsonl", "config.json", "meta.json", "train.out") and len(parts) <= 3
    return False


def _sha256(p: Path) -> str:
    from .export import sha256  # the digest the bundle's model.json records (torch is loaded lazily)

    return sha256(p)


def _bundles(run: Path) -> dict[str, dict[str, str]]:
    """``{"STEP/bundle": {file: sha256}}`` of every export step's bundle in ``run``."""
    out = {}
    for d in sorted(run.glob("*export*/bundle")):
        if (d.parent / "src").is_dir() and (d / "model.json").is_file():
            out[d.relative_to(run).as_posix()] = {f.name: _sha256(f) for f in sorted(d.iterdir()) if f.is_file()}
    return out


def pack(run: Path, out: Path, name: str, git: str | None = None) -> dict:
    """Writes the pack of the finished run directory ``run`` (experiment ``name``) to ``out``;
    returns its manifest. Refuses a run that has not finished (no ``steps/eval*.json``) and a
    pack over :data:`MAX_BYTES`."""
    if not (run / "experiment.json").is_file():
        raise StateError(f"{run}: no experiment.json: not a run directory")
    if not list((run / "steps").glob("eval*.json")):
        raise StateError(f"{run}: no finished eval step: run the experiment to its end before packing it")
    locks = [p.name for p in (run / "steps").glob("*.lock") if StepLock.held(p)]
    if locks:
        raise StateError(f"{run}: steps {', '.join(locks)} are being run: pack it once they end")
    files = sorted(p for p in run.rglob("*") if p.is_file() and _keep(p.relative_to(run).as_posix()))
    bundles = _bundles(run)
    for b in bundles:
        if not (run / b).parent.joinpath("src", "rcnn.pt").is_file():
            raise StateError(f"{run / b}: its src/ has no rcnn.pt: the bundle could not be exported again")
    manifest = {"experiment": name, "packed": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "git": git,
                "files": len(files), "bundles": bundles,
                "left_out": "exported bundles (exported again from src/ on restore), checkpoints, det-*, realcal-*"}
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    first_of: dict[tuple[int, str], str] = {}  # (size, sha256) -> the first member with them
    try:
        with tarfile.open(tmp, "w:gz", compresslevel=9) as tar:
            data = (json.dumps(manifest, indent=2) + "\n").encode()
            info = tarfile.TarInfo(MANIFEST)
            info.size, info.mtime, info.mode = len(data), int(time.time()), 0o644
            tar.addfile(info, io.BytesIO(data))
            for p in files:
                rel = p.relative_to(run).as_posix()
                key = (p.stat().st_size, _sha256(p))
                info = tar.gettarinfo(str(p), arcname=rel)
                info.uid = info.gid = 0
                info.uname = info.gname = ""
                if key in first_of:
                    info.type, info.linkname, info.size = tarfile.LNKTYPE, first_of[key], 0
                    tar.addfile(info)
                    continue
                first_of[key] = rel
                with open(p, "rb") as f:
                    tar.addfile(info, f)
        size = tmp.stat().st_size
        if size > MAX_BYTES:
            big = sorted(files, key=lambda q: -q.stat().st_size)[:3]
            raise StateError(f"{out}: the pack of {run} would be {size / 2**20:.1f} MB, over 20 MB (largest: "
                             + ", ".join(f"{q.relative_to(run)} {q.stat().st_size / 2**20:.1f} MB" for q in big) + ")")
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)
    manifest["bytes"] = out.stat().st_size
    return manifest


def read_manifest(src: Path) -> tuple[dict, dict]:
    """The pack's manifest and its ``experiment.json``."""
    try:
        with tarfile.open(src, "r:gz") as tar:
            man = tar.extractfile(MANIFEST)
            exp = tar.extractfile("experiment.json")
            if man is None or exp is None:
                raise StateError(f"{src}: no {MANIFEST} or experiment.json: not a run pack")
            return json.loads(man.read()), json.loads(exp.read())
    except (tarfile.TarError, KeyError, OSError, json.JSONDecodeError) as e:
        raise StateError(f"{src}: not a readable run pack ({e})") from e


def restore(src: Path, run: Path, python: str, env: dict | None = None) -> dict:
    """Extracts pack ``src`` into the (missing) run directory ``run`` and exports each bundle
    again from its ``src/``, checking every file's sha256 against the manifest; the directory
    appears only when all of that has succeeded. Returns the manifest."""
    if run.exists():
        raise StateError(f"{run} exists: remove it to restore {src} instead")
    manifest, _ = read_manifest(src)
    work = run.with_name(f".{run.name}.restore-{os.getpid()}")
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    try:
        with tarfile.open(src, "r:gz") as tar:
            tar.extractall(work, filter="data")
        (work / MANIFEST).unlink()
        for rel, want in manifest.get("bundles", {}).items():
            bundle = work / rel
            src_dir = bundle.parent / "src"
            log = bundle.parent / "export.out"
            with open(log, "ab") as f:
                f.write(f"\n$ (restore of {src.name}) python -m cumodels.export {src_dir} --out {bundle}\n".encode())
                f.flush()
                rc = subprocess.run([python, "-m", "cumodels.export", str(src_dir), "--out", str(bundle)],
                                    stdout=f, stderr=subprocess.STDOUT, env=env, cwd=REPO / "models").returncode
            if rc != 0:
                tail = "\n".join(log.read_text(errors="replace").splitlines()[-15:])
                raise StateError(f"{src}: exporting {rel} again failed (exit {rc}); the end of its log:\n{tail}")
            got = {f.name: _sha256(f) for f in sorted(bundle.iterdir()) if f.is_file()}
            if got != want:
                bad = sorted(k for k in set(got) | set(want) if got.get(k) != want.get(k))
                raise StateError(
                    f"{src}: {rel} exported again differs from the packed run's in {', '.join(bad)} (another "
                    "torch or onnx version?): its out-of-fold sidecars name the original bundle's digest, so "
                    "the restored run would not match them; run the experiment again instead")
        work.rename(run)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)  # nothing half-restored is left behind
        raise
    return manifest


def pack_path(name: str, state: Path = STATE_DIR) -> Path:
    """Where experiment ``name``'s committed pack is."""
    return state / f"{name}.tar.gz"
