"""`python -m cumodels.experiment table [--write FILE]`: the results table rendered from a
results file, printed or written between the markers of a Markdown file."""
import json
from pathlib import Path

from cumodels import experiment as E
from cumodels import results as R


def _ap(mod3d: float, modbev: float) -> dict:
    return {"Car": {"3d": {"R40": [60.0, mod3d, 30.0], "R11": [0, 0, 0]},
                    "bev": {"R40": [70.0, modbev, 40.0], "R11": [0, 0, 0]}}}


LINES = [
    {"experiment": "sim-only", "measure": "out-of-fold, 4 folds by drive, 100 frames", "ap": _ap(42.4918, 55.8768),
     "frames": 100,
     "report": {"interval": {"Car": {"3d": {"R40": [[1, 2], [21.0248, 63.1954], [3, 4]]}}}}},
    {"recipe": "old-recipe", "measure": "a|b", "ap": _ap(10.0, 20.0), "frames": 15},
    {"experiment": "no-ap", "measure": "x", "ap": None, "frames": None},
]


def _write(path: Path, lines: list[dict]) -> Path:
    path.write_text("".join(json.dumps(x) + "\n" for x in lines) + "\n")
    return path


def test_table_rows(tmp_path, capsys):
    res = _write(tmp_path / "results.jsonl", LINES)
    assert E.main(["--results", str(res), "table"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("| experiment | measure | Car 3D R40 mod")
    assert out[2] == "| `sim-only` | out-of-fold, 4 folds by drive, 100 frames | 42.49 [21.0, 63.2] | 55.88 | - | 100 | - | - |"
    assert out[3] == "| `old-recipe` | a\\|b | 10.00 | 20.00 | - | 15 | - | - |"  # no interval, the recipe key
    assert out[4] == "| `no-ap` | x | - | - | - | - | - | - |"
    assert len(out) == 5


def test_a_rerun_replaces_its_row_in_place(tmp_path, capsys):
    rerun = {**LINES[2], "ap": _ap(11.0, 22.0), "frames": 7}
    res = _write(tmp_path / "results.jsonl", [*LINES, rerun])
    assert E.main(["--results", str(res), "table"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 5 and out[4] == "| `no-ap` | x | 11.00 | 22.00 | - | 7 | - | - |"


def test_synthetic_val_lines_are_columns_of_their_experiments_row(tmp_path, capsys):
    sv = {"experiment": "sim-only", "role": "synthetic-val", "eval_set": "synthetic-val500", "measure": "fold 0",
          "ap": _ap(75.931, 80.0), "frames": 500, "ms_per_scan": 81.44,
          "report": {"interval": {"Car": {"3d": {"R40": [[1, 2], [72.04, 79.5], [3, 4]]}}}}}
    alone = {**sv, "experiment": "only-synval", "ms_per_scan": None, "report": {}}
    older = {**sv, "ap": _ap(1.0, 1.0), "ms_per_scan": 999.0}
    res = _write(tmp_path / "results.jsonl", [older, *LINES, sv, alone])
    assert E.main(["--results", str(res), "table"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].endswith("| frames | synthetic val 3D mod (fold 0) | ms/scan |")
    # the last synthetic-val line of sim-only fills its row; no row of its own
    assert out[2] == ("| `sim-only` | out-of-fold, 4 folds by drive, 100 frames | 42.49 [21.0, 63.2] | 55.88 | - | 100 "
                      "| 75.93 [72.0, 79.5] | 81 |")
    # an experiment with only a synthetic-val line is a row with that line's columns only
    assert out[5] == "| `only-synval` on synthetic-val500 | fold 0 | - | - | - | - | 75.93 | - |"
    assert len(out) == 6


def test_table_write_between_markers(tmp_path):
    res = _write(tmp_path / "results.jsonl", LINES[:1])
    doc = tmp_path / "README.md"
    doc.write_text(f"# t\n\nbefore\n{E.TABLE_BEGIN}\nold table\n{E.TABLE_END}\nafter\n")
    assert E.main(["--results", str(res), "table", "--write", str(doc)]) == 0
    text = doc.read_text()
    assert text.startswith("# t\n\nbefore\n" + E.TABLE_BEGIN + "\n| experiment |")
    assert "old table" not in text and "42.49 [21.0, 63.2]" in text
    assert text.endswith(E.TABLE_END + "\nafter\n")
    once = text
    assert E.main(["--results", str(res), "table", "--write", str(doc)]) == 0
    assert doc.read_text() == once  # idempotent


def test_table_errors(tmp_path, capsys):
    doc = tmp_path / "README.md"
    doc.write_text("no markers\n")
    res = _write(tmp_path / "results.jsonl", LINES[:1])
    assert E.main(["--results", str(res), "table", "--write", str(doc)]) == 2
    assert "markers" in capsys.readouterr().err
    assert doc.read_text() == "no markers\n"
    bad = tmp_path / "bad.jsonl"
    bad.write_text("{not json\n")
    assert E.main(["--results", str(bad), "table"]) == 2
    # a missing results file is an empty table
    assert E.main(["--results", str(tmp_path / "none.jsonl"), "table"]) == 0
    assert len(capsys.readouterr().out.splitlines()) == 2


def test_table_of_the_committed_results():
    lines = E.read_results(E.RESULTS)
    table = E.results_table(lines)
    names = {R.row_name(x) for x in lines if x.get("role") != "synthetic-val"}
    assert table.count("\n") == 2 + len(names)  # one row per experiment: synval lines are columns
    sv = [x for x in lines if x.get("role") == "synthetic-val"]
    assert sv and all(f"`{x['experiment']}`" in names for x in sv)
