"""Paths in a model bundle's provenance (``model.json`` ``training``), written so that they say
where things are without naming the machine: a path inside the repository is written relative
to it, one under the home directory as ``~/...``, any other absolute path by its last two
components under ``<elsewhere>/``. A command's words are rewritten the same way, and the
script path ``.../cumodels/train.py`` becomes ``python -m cumodels.train``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[3]


def portable_path(p: str | os.PathLike, repo: Path = REPO, home: Path | None = None) -> str:
    """``p`` relative to the repository, or as ``~/...``, or ``<elsewhere>/a/b``; a relative
    path is kept as it is."""
    s = str(p)
    if not os.path.isabs(s):
        return s
    q = Path(os.path.normpath(s))
    home = Path(os.path.expanduser("~")) if home is None else home
    for base, prefix in ((repo.resolve(), ""), (home, "~/")):
        if q == base:
            return "." if not prefix else "~"
        if q.is_relative_to(base):
            return prefix + q.relative_to(base).as_posix()
    return "<elsewhere>/" + "/".join(q.parts[-2:])


def portable_command(argv: list[str] | str, repo: Path = REPO, home: Path | None = None) -> str:
    """A command line with every absolute path made portable (``portable_path``), also in
    ``--opt=/abs`` form; a first word ending in ``cumodels/<mod>.py`` becomes
    ``python -m cumodels.<mod>``."""
    words = argv.split() if isinstance(argv, str) else list(argv)
    out = []
    for i, w in enumerate(words):
        if i == 0 and w.endswith(".py") and Path(w).parent.name == "cumodels":
            out.append(f"python -m cumodels.{Path(w).stem}")
            continue
        key, eq, val = w.partition("=")
        if eq and key.startswith("-") and os.path.isabs(val):
            out.append(f"{key}={portable_path(val, repo, home)}")
        else:
            out.append(portable_path(w, repo, home) if os.path.isabs(w) else w)
    return " ".join(out)


def portable_meta(meta: dict, repo: Path = REPO, home: Path | None = None) -> dict:
    """A copy of a run's ``meta.json`` with ``command`` and every absolute path string made
    portable (nested dicts and lists included)."""

    def fix(k, v):
        if isinstance(v, dict):
            return {kk: fix(kk, vv) for kk, vv in v.items()}
        if isinstance(v, list):
            return [fix(k, x) for x in v]
        if isinstance(v, str):
            if k == "command":
                return portable_command(v, repo, home)
            if os.path.isabs(v):
                return portable_path(v, repo, home)
        return v

    return {k: fix(k, v) for k, v in meta.items()}


def absolute_paths(obj, at: str = "") -> list[str]:
    """Where ``obj`` (parsed JSON) holds an absolute path: each string word starting with ``/``
    (or ``C:\\``-style) and a name character, as ``key.path: word``."""
    found = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            found += absolute_paths(v, f"{at}.{k}" if at else k)
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            found += absolute_paths(v, f"{at}[{i}]")
    elif isinstance(obj, str):
        for w in obj.split():
            val = w.partition("=")[2] if w.startswith("-") and "=" in w else w
            if re.match(r"(/|[A-Za-z]:[\\/])[\w.~-]", val):
                found.append(f"{at}: {w}")
    return found
