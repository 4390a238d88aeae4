"""``models/results.jsonl`` and the results table of ``models/README.md`` generated from it.

Each finished evaluation of an experiment appends one JSON line (:mod:`cumodels.experiment`);
:func:`results_table` renders the lines as a Markdown table, one row each in file order, and
:func:`write_table` puts it between the markers of a document (``python -m cumodels.experiment
table --write models/README.md``).
"""

from __future__ import annotations

import json
from pathlib import Path

from .experiment_spec import ExperimentError
from .provenance import REPO

RESULTS = REPO / "models" / "results.jsonl"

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


def row_name(line: dict) -> str:
    """The experiment, with its variant (loss, epoch) and evaluation set where it has them."""
    name = f"`{line.get('experiment') or line.get('recipe') or '?'}`"
    v = line.get("variant") or {}
    parts = ([v["loss"]] if v.get("loss") else []) + ([f"epoch {v['epoch']}"] if v.get("epoch") else [])
    if parts:
        name += f" ({', '.join(parts)})"
    if line.get("eval_set"):
        name += f" on {line['eval_set']}"
    return name


def _ap_cell(line: dict | None, metric: str = "3d") -> str:
    """Car R40 moderate with its interval where the line has one, or ``-``."""
    ap = None if line is None else _ap_mod(line, metric)
    if ap is None:
        return "-"
    iv = _interval_mod(line, metric)  # type: ignore[arg-type]
    return f"{ap:.2f}" + ("" if iv is None else f" [{iv[0]:.1f}, {iv[1]:.1f}]")


def results_table(lines: list[dict]) -> str:
    """A Markdown table of result lines (``results.jsonl``), one row per row name (its last
    line: a rerun replaces the row, in the place of its first line): experiment, measure,
    pooled Car 3D R40 moderate with its 95 % interval (the line's ``report.interval``, where the
    evaluation had ``--bootstrap``), BEV R40 moderate, the paired differences of ``cv.compare``
    (this minus the other, with the paired bootstrap's interval), frames, then the experiment's
    ``synval`` line (``role`` ``synthetic-val``; its last): synthetic val Car 3D R40 moderate and
    ``cu detect``'s ms/scan. A synthetic-val line of an experiment without a row of its own is a
    row."""
    rows = ["| experiment | measure | Car 3D R40 mod [95 % interval] | BEV R40 mod | paired 3D difference | frames "
            "| synthetic val 3D mod (fold 0) | ms/scan |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    last: dict[str, dict] = {}
    synval: dict[str, dict] = {}
    for line in lines:
        if line.get("role") == "synthetic-val":
            synval[f"`{line.get('experiment')}`"] = line
        else:
            last[row_name(line)] = line
    for name, line in synval.items():
        if name not in last:
            last[row_name(line)] = line
    for name, line in last.items():
        own = line.get("role") == "synthetic-val"
        sv = line if own else synval.get(name)
        measure = str(line.get("measure", "")).replace("|", "\\|")
        frames = line.get("frames")
        paired = "; ".join(_paired_mod(line)) or "-"
        ms = None if sv is None else sv.get("ms_per_scan")
        bev = None if own else _ap_mod(line, "bev")
        rows.append(f"| {name} | {measure} | {'-' if own else _ap_cell(line)} | "
                    f"{'-' if bev is None else f'{bev:.2f}'} | {paired} | "
                    f"{'-' if frames is None or own else frames} | {_ap_cell(sv)} | {'-' if ms is None else f'{ms:.0f}'} |")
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
