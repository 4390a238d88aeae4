"""Cross-validation folds by drive: the ``<id> TAB <drive>`` file, the cars of a frame, and the
balanced assignment of whole drives to folds (:func:`assign_folds`) that ``cv`` experiments use."""

from __future__ import annotations

from pathlib import Path

from .experiment_spec import ExperimentError
from .layout import KittiRoot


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
