"""The processes of an experiment's run: logged child processes that stop cleanly on a signal,
the lock of a step, the ``cu`` binary, a missing synthetic dataset made with ``cu synth``, the
run directories' parent and the git commit."""

from __future__ import annotations

import dataclasses
import fcntl
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .provenance import REPO, portable_meta

if TYPE_CHECKING:
    from .experiment_spec import Synth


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


def make_dataset(text: str, root: Path, synth: Synth, cu: Path) -> None:
    """Writes the missing synthetic dataset ``root`` with ``cu synth`` (into a temporary
    directory renamed at the end, ``ROOT/synth.json`` recording the flags); another process
    making it is waited for."""
    need_cu(cu)
    root.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(root.with_name(f".{root.name}.lock"), os.O_CREAT | os.O_RDWR, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)  # blocking: one process makes it, the others then find it
        if root.is_dir():
            return
        tmp = root.with_name(f".{root.name}.partial")
        if tmp.exists():
            shutil.rmtree(tmp)  # what a stopped run left
        argv = synth.argv(cu, tmp)
        print(f"experiment: making {text} at {root}: {' '.join(argv[1:])}", file=sys.stderr, flush=True)
        run_logged(argv, root.with_name(f".{root.name}.synth.log"))
        (tmp / "synth.json").write_text(json.dumps({"dataset": text, "synth": dataclasses.asdict(synth),
                                                    "command": portable_meta({"c": " ".join(argv)})["c"]}, indent=2))
        tmp.rename(root)
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)
