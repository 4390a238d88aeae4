"""The calibration screens of models/scripts on a constructed ``cumodels.realcal`` run whose
errors are known: one drive's boxes are 0.1 m too short, the others' errors are zero mean."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def fake_run(root: Path, h_shift: float = 0.0) -> Path:
    """4 folds; fold 0 is drive A (40 boxes, h error +0.1), folds 1-3 are drives B-G (10 boxes each);
    ``h_shift`` is added to every h error (the same frames, another recipe)."""
    rng = np.random.default_rng(1)
    (root / "splits").mkdir(parents=True)
    (root / "realcal-isotonic" / "explain").mkdir(parents=True)
    dets, groups, folds = [], [], [[], [], [], []]
    drives = [("A", 0, 40)] + [(d, 1 + i % 3, 10) for i, d in enumerate("BCDEFG")]
    n = 0
    for drive, fold, count in drives:
        for _ in range(count):
            frame = f"{n:06d}"
            n += 1
            folds[fold].append(frame)
            groups.append(f"{frame}\t{drive}")
            err = rng.normal(0.0, 0.05, 7)
            err[3] = (0.1 if drive == "A" else 0.0) + rng.normal(0.0, 0.01) + h_shift
            jitter = rng.normal(0.0, 0.05, 3)
            box = {"x": 1.0, "y": 1.7 + jitter[0], "z": 20.0, "h": 1.5 + jitter[1], "w": 1.6 + jitter[2],
                   "l": 3.9, "ry": 0.0}
            dets.append({"frame": frame, "matched_gt": 0, "calibrated": {"recovered": [0.0025] * 7},
                         "gt": {"param_errors": err.tolist()}, "box3": box})
    dets.append({"frame": "000000", "matched_gt": None, "calibrated": None})  # a false positive: left out
    for k, ids in enumerate(folds):
        (root / "splits" / f"fold{k}-test.txt").write_text("\n".join(ids) + "\n")
    (root / "splits" / "groups.tsv").write_text("\n".join(groups) + "\n")
    (root / "realcal-isotonic" / "explain" / "detections.json").write_text(json.dumps(dets))
    return root


def screen(name: str, *args: str) -> list[list[str]]:
    r = subprocess.run([sys.executable, str(SCRIPTS / name), *args], capture_output=True, text=True,
                       cwd=SCRIPTS, check=True)
    return [[c.strip() for c in line.split("|")] for line in r.stdout.splitlines() if line.count("|") >= 3]


def test_fold_sizes_finds_the_drive_bias_with_its_interval(tmp_path):
    rows = screen("fold_sizes.py", str(fake_run(tmp_path)), "--bootstrap", "200")
    h = {r[1]: r for r in rows if r[0] == "h"}
    assert h["0"][2] == "40" and abs(float(h["0"][5]) - 0.1) < 0.005
    assert all(abs(float(h[k][5])) < 0.01 for k in "123")
    # Pooled: 40 of 100 boxes carry +0.1; the drive bootstrap's interval spans drive A in or out.
    mean, lo, hi = (float(v) for v in h["all"][5].replace("[", "").replace("]", "").replace(",", "").split())
    assert abs(mean - 40 * 0.1 / 100) < 0.005 and lo < 0.02 and hi > 0.06
    top = {r[1]: r for r in rows if r[0] == "top y"}
    centre = {r[1]: r for r in rows if r[0] == "centre height"}
    # The top (y - h) follows y - h; the centre's height (up) is -(y - h / 2).
    y0 = float({r[1]: r for r in rows if r[0] == "y"}["0"][5])
    assert abs(float(top["0"][5]) - (y0 - float(h["0"][5]))) < 3e-3
    assert abs(float(centre["0"][5]) + (y0 - float(h["0"][5]) / 2)) < 3e-3


def test_drive_weights_scores_every_parameter_and_fit(tmp_path):
    rows = screen("drive_weights.py", str(fake_run(tmp_path)))
    fits = {(r[0], r[1]): r for r in rows[1:]}
    assert len(fits) == 7 * 4
    for r in fits.values():
        assert 0 <= float(r[2]) <= 1 and 0 <= float(r[3]) <= 1 and float(r[4]) > 0
    # x has no bias and the predicted variance is its own: near-calibrated under every fit.
    assert float(fits[("x", "box")][4]) < 1.6
    # h: drive A's bias is unseen when fold 0 is held out, so no fit calibrates it there.
    assert float(fits[("h", "box")][4]) > 2


def test_fold_sizes_pairs_two_runs_on_the_same_drives(tmp_path):
    a, b = fake_run(tmp_path / "a"), fake_run(tmp_path / "b", h_shift=-0.05)
    r = subprocess.run([sys.executable, str(SCRIPTS / "fold_sizes.py"), str(b), "--against", str(a),
                        "--bootstrap", "200"], capture_output=True, text=True, cwd=SCRIPTS, check=True)
    paired = r.stdout.split("paired:")[1]
    rows = {c[0]: c for c in ([x.strip() for x in line.split("|")] for line in paired.splitlines()) if len(c) == 5}
    # The same boxes with h 0.05 m less error: the difference is -0.05 in every resample.
    diff, lo, hi = (float(v) for v in rows["h"][3].replace("[", "").replace("]", "").replace(",", "").split())
    assert abs(diff + 0.05) < 1e-3 and abs(lo + 0.05) < 1e-3 and abs(hi + 0.05) < 1e-3
    # y did not change: no difference at all.
    assert rows["y"][3].startswith("+0.000") or rows["y"][3].startswith("-0.000")
    # The top (y - h) moves up by the same 0.05 m.
    assert rows["top y"][3].startswith("+0.050")
