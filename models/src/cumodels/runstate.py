"""The state of a training run that outlives a step: its JSON-lines log, atomic checkpoint
writes, the process's RNG states (a mid-epoch resume restores them), the deferred stop on SIGTERM /
SIGINT, and the process group of a ``torchrun`` run."""

from __future__ import annotations

import json
import os
import random
import signal
import time
from pathlib import Path

import numpy as np
import torch

class Logger:
    def __init__(self, path: Path | None, **fixed):
        self.f = open(path, "a") if path else None
        self.fixed = {k: v for k, v in fixed.items() if v is not None}

    def __call__(self, **rec):
        rec = {**self.fixed, **rec, "time": round(time.time(), 3)}
        line = json.dumps(rec)
        print(line, flush=True)
        if self.f:
            self.f.write(line + "\n")
            self.f.flush()


def save_atomic(obj, path: Path):
    """``torch.save`` to a temporary file beside ``path``, flushed to disk, then renamed over
    ``path``: a reader (or a resume after a crash) sees the old file or the new one, never a part."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path)


def rng_state() -> dict:
    """Every RNG state of this process that training draws from (or might): python, numpy's
    global one, torch's CPU and (when there is one) CUDA generators."""
    st = {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        st["cuda"] = torch.cuda.get_rng_state_all()
    return st


def set_rng_state(st: dict) -> None:
    """Restores what :func:`rng_state` returned."""
    random.setstate(st["python"])
    np.random.set_state(st["numpy"])
    torch.set_rng_state(st["torch"])
    if "cuda" in st and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(st["cuda"])


class Stopped(Exception):
    """A stage stopped before its end, its checkpoint written (``--stop-after``, or ``signum``)."""

    def __init__(self, stage: str, step: int, signum: int | None):
        super().__init__(f"{stage}: stopped at step {step}" + (f" (signal {signum})" if signum else ""))
        self.stage, self.step, self.signum = stage, step, signum


class _StopSignals:
    """While active (one process, main thread): the first SIGTERM / SIGINT only sets ``signum``,
    so that the step under way finishes and a checkpoint is written; a second one acts as usual."""

    def __init__(self, enable: bool):
        self.signum: int | None = None
        self.enable = enable
        self.old: dict = {}

    def _handle(self, signum, _frame):
        self.signum = signum
        for s, h in self.old.items():  # a second signal is not deferred
            signal.signal(s, h)

    def __enter__(self):
        import threading

        if self.enable and threading.current_thread() is threading.main_thread():
            for s in (signal.SIGTERM, signal.SIGINT):
                self.old[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc):
        for s, h in self.old.items():
            signal.signal(s, h)
        self.old = {}


def dist_info():
    ws = int(os.environ.get("WORLD_SIZE", "1"))
    if ws > 1:
        import torch.distributed as dist

        if not dist.is_initialized():
            dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
        return dist.get_rank(), ws
    return 0, 1
