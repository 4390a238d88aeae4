#!/usr/bin/env python3
"""Seeded generator of KITTI-like ground truth + detections for evaluator tests.

Usage:
    python3 gen_eval_fixture.py --out DIR --frames N --seed S

Writes (standard library only, deterministic for a given --frames/--seed):
    DIR/training/label_2/NNNNNN.txt   ground truth, 15 fields per line
        type trunc occ alpha x1 y1 x2 y2 h w l x y z ry
    DIR/pred/NNNNNN.txt               detections, 16 fields per line (+ score)
    DIR/ImageSets/val.txt             all frame ids 000000 .. N-1, one per line

Every frame gets a label file AND a pred file.  A frame without detections gets
an EMPTY pred file, so the official C++ devkit (which refuses to run when any
result file is missing) can read the directory as is.  `cu eval` treats a
missing pred file exactly like an empty one.

The data is built to exercise the rules of the official devkit (see
../shared/KITTI-EVAL.md):
  * GT classes Car, Pedestrian, Cyclist, Van, Person_sitting, Truck, Tram,
    Misc and DontCare (DontCare written as real KITTI does:
    "DontCare -1 -1 -10 x1 y1 x2 y2 -1 -1 -1 -1000 -1000 -1000 -10");
  * occlusion 0/1/2/3, truncation spread over 0..1 including 0.14/0.15/0.16,
    0.29/0.30/0.31, 0.49/0.50/0.51;
  * 2D heights spread, including exactly 40.00 and 25.00 px, values just
    around them and many below 25 px (far objects);
  * detections: jittered GT (tight and loose, so 2D/BEV/3D IoU straddle 0.5
    and 0.7), detections tuned to an IoU within ~1e-6..3e-3 of 0.5 / 0.7 in
    2D, BEV or 3D (never closer than 1e-6, so f64 implementations agree),
    duplicates (some exact copies of a line), pure false positives, Car
    detections on Van/Truck/Tram/Misc GT, Pedestrian on Person_sitting and on
    Cyclist GT, detections whose 2D height is forced below/at 25 and 40 px,
    small detections of another class lying on a GT (they are "ignored" and may
    take the GT in the devkit), detections inside / partly inside DontCare
    regions, frames with no GT, frames with no detections, tied scores,
    alpha = ry - atan2(x, z) + noise (sometimes flipped), and a few lower-case
    class names.
  * camera-frame geometry: x in [-20, 20], y (bottom face) in [1.45, 2.05],
    z in [3, 70] m (denser near the camera), KITTI-like sizes, ry in [-pi, pi]; 2D boxes are the
    projection of the 3D box with a KITTI P2-like camera, clipped to the
    1242x375 image.  Numbers have 2 decimals (scores 4), like KITTI files.

Determinism: only random.Random(seed) is used and all numbers are written
with explicit %-formatting.  math.sin/cos/atan2 come from the platform libm;
on any IEEE-754 machine they agree to the last bit or nearly so, and the
tuning code never picks a candidate that is within 1e-6 of a threshold, so the
output is the same on every machine we know of.  `--sha256` prints a digest of
the written files to check a regeneration.
"""

import argparse
import hashlib
import math
import os
import random

IMG_W, IMG_H = 1242.0, 375.0
FOCAL, CX, CY = 721.5377, 609.5593, 172.854  # KITTI P2 (translation ignored)
MIN_OVERLAP = {"Car": 0.7, "Pedestrian": 0.5, "Cyclist": 0.5}

# (h, w, l) mean and relative spread, metres, roughly the KITTI statistics
SIZES = {
    "Car": ((1.53, 1.63, 3.88), 0.08),
    "Van": ((2.21, 1.90, 5.08), 0.10),
    "Truck": ((3.25, 2.59, 10.11), 0.15),
    "Tram": ((3.53, 2.54, 16.09), 0.10),
    "Misc": ((1.91, 1.51, 3.58), 0.25),
    "Pedestrian": ((1.76, 0.66, 0.84), 0.08),
    "Person_sitting": ((1.27, 0.59, 0.80), 0.10),
    "Cyclist": ((1.74, 0.60, 1.76), 0.08),
}
GT_CLASSES = [
    ("Car", 44), ("Pedestrian", 14), ("Cyclist", 9), ("Van", 6),
    ("Person_sitting", 3), ("Truck", 3), ("Tram", 2), ("Misc", 3),
    ("DontCare", 16),
]
SPECIAL_TRUNC = [0.15, 0.30, 0.50, 0.14, 0.16, 0.29, 0.31, 0.49, 0.51]
SPECIAL_HEIGHT = [40.00, 25.00, 39.99, 40.01, 24.99, 25.01, 40.00, 25.00]
SMALL_DET_HEIGHT = [39.99, 40.00, 39.50, 24.99, 25.00, 24.50, 38.00, 20.00]


def f2(v):
    """KITTI-style 2-decimal formatting (no '-0.00')."""
    s = "%.2f" % v
    return "0.00" if s == "-0.00" else s


def r2(v):
    return float(f2(v))


def wrap(a):
    while a > math.pi:
        a -= 2.0 * math.pi
    while a < -math.pi:
        a += 2.0 * math.pi
    return a


def weighted(rng, items):
    tot = sum(w for _, w in items)
    u = rng.random() * tot
    for name, w in items:
        u -= w
        if u < 0:
            return name
    return items[-1][0]


# ---------------------------------------------------------------- geometry --
def bev_corners(x, z, l, w, ry):
    """Same corner order/rotation as the devkit's toPolygon (camera x, z)."""
    c, s = math.cos(ry), math.sin(ry)
    pts = []
    for a, b in ((l / 2, w / 2), (l / 2, -w / 2), (-l / 2, -w / 2), (-l / 2, w / 2)):
        pts.append((c * a + s * b + x, -s * a + c * b + z))
    return pts


def poly_area(p):
    a = 0.0
    for i in range(len(p)):
        x1, y1 = p[i]
        x2, y2 = p[(i + 1) % len(p)]
        a += x1 * y2 - x2 * y1
    return a / 2.0


def ccw(p):
    return p if poly_area(p) >= 0 else p[::-1]


def clip_convex(subject, clipper):
    """Sutherland-Hodgman; both polygons convex and counter-clockwise."""
    out = subject
    n = len(clipper)
    for i in range(n):
        if not out:
            break
        ax, ay = clipper[i]
        bx, by = clipper[(i + 1) % n]
        inp, out = out, []

        def side(p):
            return (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax)

        for j in range(len(inp)):
            p, q = inp[j], inp[(j + 1) % len(inp)]
            sp, sq = side(p), side(q)
            if sp >= 0:
                out.append(p)
            if (sp >= 0) != (sq >= 0):
                t = sp / (sp - sq)
                out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
    return out


def bev_inter(a, b):
    pa = ccw(bev_corners(a["x"], a["z"], a["l"], a["w"], a["ry"]))
    pb = ccw(bev_corners(b["x"], b["z"], b["l"], b["w"], b["ry"]))
    inter = clip_convex(pa, pb)
    return abs(poly_area(inter)) if len(inter) >= 3 else 0.0


def iou_bev(a, b):
    i = bev_inter(a, b)
    return i / (a["l"] * a["w"] + b["l"] * b["w"] - i)


def iou_3d(a, b):
    i = bev_inter(a, b)
    ov = max(0.0, min(a["y"], b["y"]) - max(a["y"] - a["h"], b["y"] - b["h"]))
    iv = i * ov
    return iv / (a["h"] * a["w"] * a["l"] + b["h"] * b["w"] * b["l"] - iv)


def iou_2d(a, b):
    w = min(a["x2"], b["x2"]) - max(a["x1"], b["x1"])
    h = min(a["y2"], b["y2"]) - max(a["y1"], b["y1"])
    if w <= 0 or h <= 0:
        return 0.0
    i = w * h
    aa = (a["x2"] - a["x1"]) * (a["y2"] - a["y1"])
    ab = (b["x2"] - b["x1"]) * (b["y2"] - b["y1"])
    return i / (aa + ab - i)


def project(o):
    """2D box of the projected 3D box, clipped to the image; None if unusable."""
    c, s = math.cos(o["ry"]), math.sin(o["ry"])
    us, vs = [], []
    for dx, dz in ((1, 1), (1, -1), (-1, -1), (-1, 1)):
        for dy in (0.0, -o["h"]):
            px = dx * o["l"] / 2
            pz = dz * o["w"] / 2
            X = c * px + s * pz + o["x"]
            Z = -s * px + c * pz + o["z"]
            Y = dy + o["y"]
            if Z < 0.5:
                return None
            us.append(FOCAL * X / Z + CX)
            vs.append(FOCAL * Y / Z + CY)
    u1, u2, v1, v2 = min(us), max(us), min(vs), max(vs)
    full = (u2 - u1) * (v2 - v1)
    cu1, cu2 = max(0.0, u1), min(IMG_W - 1, u2)
    cv1, cv2 = max(0.0, v1), min(IMG_H - 1, v2)
    if cu2 - cu1 < 2 or cv2 - cv1 < 2:
        return None
    vis = (cu2 - cu1) * (cv2 - cv1) / full
    return cu1, cv1, cu2, cv2, 1.0 - vis


# --------------------------------------------------------------- objects --
def rounded(o):
    for k in ("x1", "y1", "x2", "y2", "h", "w", "l", "x", "y", "z", "ry", "alpha"):
        if k in o:
            o[k] = r2(o[k])
    return o


def alpha_of(x, z, ry):
    return wrap(ry - math.atan2(x, z))


def sample_gt(rng, cls, placed):
    (hm, wm, lm), sd = SIZES[cls]
    for _ in range(30):
        z = 3.0 + 67.0 * rng.random() ** 1.5
        lo = max(-20.0, (-150.0 - CX) * z / FOCAL)
        hi = min(20.0, (IMG_W + 150.0 - CX) * z / FOCAL)
        o = {
            "type": cls,
            "h": hm * (1 + rng.gauss(0, sd)),
            "w": wm * (1 + rng.gauss(0, sd)),
            "l": lm * (1 + rng.gauss(0, sd)),
            "x": rng.uniform(lo, hi),
            "y": rng.uniform(1.45, 2.05),
            "z": z,
            "ry": rng.uniform(-math.pi, math.pi),
        }
        rounded(o)
        rad = 0.5 * math.hypot(o["l"], o["w"])
        allow_overlap = rng.random() < 0.04
        if not allow_overlap and any(
            math.hypot(o["x"] - p["x"], o["z"] - p["z"]) < rad + p["rad"] + 0.2 for p in placed
        ):
            continue
        pr = project(o)
        if pr is None:
            continue
        o["x1"], o["y1"], o["x2"], o["y2"], geo_trunc = pr
        o["rad"] = rad
        # truncation: geometric most of the time, special values near the limits otherwise
        u = rng.random()
        if u < 0.30:
            o["trunc"] = rng.choice(SPECIAL_TRUNC)
        elif u < 0.40:
            o["trunc"] = rng.random()
        else:
            o["trunc"] = min(1.0, max(0.0, geo_trunc))
        o["occ"] = int(weighted(rng, [("0", 50), ("1", 25), ("2", 17), ("3", 8)]))
        # some 2D heights at exactly / around 40 and 25 px (keep the bottom edge)
        if rng.random() < 0.14:
            hh = rng.choice(SPECIAL_HEIGHT)
            o["y2"] = r2(o["y2"])
            o["y1"] = o["y2"] - hh
            if o["y1"] < 0:
                o["y1"] = r2(rng.uniform(100, 180))
                o["y2"] = o["y1"] + hh
        o["alpha"] = alpha_of(o["x"], o["z"], o["ry"])
        return rounded(o)
    return None


def sample_dontcare(rng):
    x1 = rng.uniform(0, IMG_W - 60)
    y1 = rng.uniform(120, 210)
    big = rng.random() < 0.5
    w = rng.uniform(40, 220) if big else rng.uniform(10, 60)
    h = rng.uniform(30, 90) if big else rng.uniform(8, 35)
    return {"type": "DontCare", "x1": r2(x1), "y1": r2(y1),
            "x2": r2(min(IMG_W - 1, x1 + w)), "y2": r2(min(IMG_H - 1, y1 + h))}


def jitter3d(rng, g, pos_sd, dim_sd, ry_sd):
    d = {
        "x": g["x"] + rng.gauss(0, pos_sd),
        "y": g["y"] + rng.gauss(0, pos_sd * 0.3),
        "z": g["z"] + rng.gauss(0, pos_sd * (1.0 + g["z"] / 40.0)),
        "h": max(0.3, g["h"] * (1 + rng.gauss(0, dim_sd))),
        "w": max(0.3, g["w"] * (1 + rng.gauss(0, dim_sd))),
        "l": max(0.3, g["l"] * (1 + rng.gauss(0, dim_sd))),
        "ry": wrap(g["ry"] + rng.gauss(0, ry_sd)),
    }
    return d


def jitter2d(rng, g, px_sd, d):
    hgt = g["y2"] - g["y1"]
    s = px_sd * max(0.4, hgt / 60.0)
    x1 = g["x1"] + rng.gauss(0, s)
    x2 = g["x2"] + rng.gauss(0, s)
    y1 = g["y1"] + rng.gauss(0, s)
    y2 = g["y2"] + rng.gauss(0, s)
    if x2 - x1 < 2:
        x2 = x1 + 2
    if y2 - y1 < 2:
        y2 = y1 + 2
    d["x1"], d["x2"] = max(0.0, x1), min(IMG_W - 1, x2)
    d["y1"], d["y2"] = max(0.0, y1), min(IMG_H - 1, y2)
    if d["x2"] - d["x1"] < 1:
        d["x1"], d["x2"] = g["x1"], g["x2"]
    return d


def det_alpha(rng, d):
    a = alpha_of(d["x"], d["z"], d["ry"]) + rng.gauss(0, 0.12)
    if rng.random() < 0.08:
        a += math.pi
    return wrap(a)


def tune(rng, g, d, metric, thr):
    """Move d (1-cm / 1-px grid, after rounding) so its IoU with g is within a
    hair of thr, on a random side, but never within 1e-6 of it."""
    side = 1 if rng.random() < 0.5 else -1
    if metric == "2d":
        W = g["x2"] - g["x1"]
        shift = W * (1 - thr) / (1 + thr) * rng.choice((1, -1))
        base = dict(d, x1=g["x1"] + shift, x2=g["x2"] + shift, y1=g["y1"], y2=g["y2"])
        grid = [(a * 0.01, b * 0.01) for a in range(-6, 7) for b in range(-3, 4)]
        fn = iou_2d
    else:
        shift = g["l"] * (1 - thr) / (1 + thr) * rng.choice((1, -1))
        base = dict(d, x=g["x"] + shift * math.cos(g["ry"]), z=g["z"] - shift * math.sin(g["ry"]),
                    ry=g["ry"], w=g["w"], l=g["l"])
        if metric == "3d":
            base["h"], base["y"] = g["h"], g["y"]
        grid = [(a * 0.01, b * 0.01) for a in range(-4, 5) for b in range(-4, 5)]
        fn = iou_3d if metric == "3d" else iou_bev
    rounded(base)
    best, best_gap = None, None
    for da, db in grid:
        c = dict(base)
        if metric == "2d":
            c["x1"], c["x2"], c["y2"] = r2(base["x1"] + da), r2(base["x2"] + da), r2(base["y2"] + db)
        else:
            c["x"], c["z"] = r2(base["x"] + da), r2(base["z"] + db)
        gap = (fn(c, g) - thr) * side
        if gap <= 1e-6:
            continue
        if best_gap is None or gap < best_gap:
            best, best_gap = c, gap
    return best if best is not None else base


class Scores:
    def __init__(self, rng):
        self.rng = rng
        self.pool = []

    def get(self, quality):
        rng = self.rng
        if self.pool and rng.random() < 0.07:
            return rng.choice(self.pool)  # exact tie with an earlier detection
        s = 0.45 + 0.5 * quality + rng.gauss(0, 0.18)
        s = min(0.9999, max(0.0001, s))
        s = float("%.4f" % s)
        self.pool.append(s)
        if len(self.pool) > 50:
            self.pool.pop(0)
        return s


def det_class_for(rng, gcls):
    if gcls in ("Car", "Pedestrian", "Cyclist"):
        if gcls == "Cyclist" and rng.random() < 0.08:
            return "Pedestrian"
        return gcls
    if gcls == "Van":
        return rng.choice(("Car", "Car", "Car", "Van"))
    if gcls == "Person_sitting":
        return rng.choice(("Pedestrian", "Pedestrian", "Person_sitting"))
    if gcls in ("Truck", "Tram", "Misc"):
        return "Car" if rng.random() < 0.3 else gcls
    return gcls


def gen_frame(rng, scores):
    gts, dets = [], []
    r = rng.random()
    n_obj = 0 if r < 0.04 else rng.randint(1, 14)
    placed = []
    for _ in range(n_obj):
        cls = weighted(rng, GT_CLASSES)
        if cls == "DontCare":
            gts.append(sample_dontcare(rng))
            continue
        o = sample_gt(rng, cls, placed)
        if o is not None:
            placed.append(o)
            gts.append(o)

    for g in gts:
        if g["type"] == "DontCare":
            u = rng.random()
            if u < 0.25:  # detection (mostly) inside the DontCare region
                dcw, dch = g["x2"] - g["x1"], g["y2"] - g["y1"]
                fx = rng.uniform(0.3, 0.9)
                fy = rng.uniform(0.6, 1.0)
                x1 = g["x1"] + rng.uniform(-0.25, 1.0 - fx) * dcw
                y1 = g["y1"] + rng.uniform(-0.2, 1.0 - fy) * dch
                cls = rng.choice(("Car", "Car", "Pedestrian", "Cyclist"))
                (hm, wm, lm), _ = SIZES[cls]
                z = rng.uniform(15, 60)
                d = {"type": cls, "x1": max(0.0, x1), "y1": max(0.0, y1),
                     "x2": min(IMG_W - 1, x1 + fx * dcw), "y2": min(IMG_H - 1, y1 + fy * dch),
                     "h": hm, "w": wm, "l": lm, "x": ((x1 + x1 + fx * dcw) / 2 - CX) * z / FOCAL,
                     "y": rng.uniform(1.5, 2.0), "z": z, "ry": rng.uniform(-math.pi, math.pi)}
                d["alpha"] = det_alpha(rng, d)
                d["score"] = scores.get(rng.random() * 0.6)
                dets.append(rounded(d))
            continue

        if rng.random() > 0.86:
            continue  # missed
        dcls = det_class_for(rng, g["type"])
        u = rng.random()
        ev = g["type"] if g["type"] in MIN_OVERLAP else "Car"
        if u < 0.16:
            # tuned to a threshold in one metric
            metric = rng.choice(("2d", "bev", "3d"))
            thr = MIN_OVERLAP.get(ev, 0.7)
            if rng.random() < 0.15:
                thr = 0.5 if thr == 0.7 else 0.7
            d = jitter3d(rng, g, 0.03, 0.01, 0.01)
            jitter2d(rng, g, 0.8, d)
            d = tune(rng, g, rounded(d), metric, thr)
            q = 0.6
        elif u < 1.0 - (0.05 + 0.35 * g["z"] / 70.0):
            d = jitter3d(rng, g, 0.04, 0.02, 0.02)
            jitter2d(rng, g, 1.5, d)
            q = 0.9
        else:
            d = jitter3d(rng, g, 0.35, 0.09, 0.25)
            jitter2d(rng, g, 5.0, d)
            q = 0.5
        d["type"] = dcls
        if rng.random() < 0.07:  # forced small 2D height (ignored detection)
            hh = rng.choice(SMALL_DET_HEIGHT)
            d["y1"] = r2(d["y2"]) - hh
            if d["y1"] < 0:
                d["y1"] = 1.0
                d["y2"] = 1.0 + hh
        d["alpha"] = det_alpha(rng, d)
        d["score"] = scores.get(q * rng.random() ** 0.5)
        rounded(d)
        dets.append(d)

        v = rng.random()
        if v < 0.03:  # exact duplicate line
            dets.append(dict(d))
        elif v < 0.10:  # near duplicate, lower or equal score
            e = jitter3d(rng, g, 0.2, 0.05, 0.1)
            jitter2d(rng, g, 3.0, e)
            e["type"] = dcls
            e["alpha"] = det_alpha(rng, e)
            e["score"] = d["score"] if rng.random() < 0.3 else float("%.4f" % (d["score"] * rng.random()))
            dets.append(rounded(e))

        if g["type"] in MIN_OVERLAP and rng.random() < 0.04:
            # small detection of another class lying on this GT
            hgt = g["y2"] - g["y1"]
            cand = [hh for hh in (39.99, 39.50, 38.00, 24.99, 24.50) if hh < hgt and hh / hgt > 0.8]
            if cand:
                hh = rng.choice(cand)
                e = jitter3d(rng, g, 0.05, 0.02, 0.03)
                e.update(x1=g["x1"], x2=g["x2"], y2=g["y2"])
                e["y1"] = r2(g["y2"]) - hh
                e["type"] = {"Car": rng.choice(("Van", "Pedestrian", "Truck")),
                             "Pedestrian": rng.choice(("Cyclist", "Person_sitting")),
                             "Cyclist": rng.choice(("Pedestrian", "Car"))}[g["type"]]
                e["alpha"] = det_alpha(rng, e)
                e["score"] = scores.get(rng.random())
                dets.append(rounded(e))

    # pure false positives
    for _ in range(rng.choice((0, 1, 1, 1, 2, 2, 2, 3))):
        cls = weighted(rng, [("Car", 55), ("Pedestrian", 20), ("Cyclist", 15), ("Van", 5), ("Truck", 5)])
        o = sample_gt(rng, cls, [])
        if o is None:
            continue
        d = {k: o[k] for k in ("x1", "y1", "x2", "y2", "h", "w", "l", "x", "y", "z", "ry")}
        d["type"] = cls
        d["alpha"] = det_alpha(rng, d)
        d["score"] = scores.get(0.25 * rng.random())
        dets.append(rounded(d))

    if rng.random() < 0.05:
        dets = []  # frame without detections (empty pred file)
    rng.shuffle(dets)
    return gts, dets


def type_name(rng, t):
    return t.lower() if rng.random() < 0.02 else t


def gt_line(rng, g):
    t = type_name(rng, g["type"])
    if g["type"] == "DontCare":
        return "%s -1 -1 -10 %s %s %s %s -1 -1 -1 -1000 -1000 -1000 -10" % (
            t, f2(g["x1"]), f2(g["y1"]), f2(g["x2"]), f2(g["y2"]))
    return " ".join([t, f2(g["trunc"]), "%d" % g["occ"]] + [f2(g[k]) for k in (
        "alpha", "x1", "y1", "x2", "y2", "h", "w", "l", "x", "y", "z", "ry")])


def det_line(rng, d):
    t = type_name(rng, d["type"])
    return " ".join([t, "-1", "-1"] + [f2(d[k]) for k in (
        "alpha", "x1", "y1", "x2", "y2", "h", "w", "l", "x", "y", "z", "ry")] + ["%.4f" % d["score"]])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--frames", type=int, required=True)
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--sha256", action="store_true", help="print a digest of all written files")
    a = ap.parse_args()
    rng = random.Random(a.seed)
    scores = Scores(rng)
    lab = os.path.join(a.out, "training", "label_2")
    pred = os.path.join(a.out, "pred")
    sets = os.path.join(a.out, "ImageSets")
    for p in (lab, pred, sets):
        os.makedirs(p, exist_ok=True)
    digest = hashlib.sha256()
    ids = []
    for i in range(a.frames):
        fid = "%06d" % i
        ids.append(fid)
        gts, dets = gen_frame(rng, scores)
        gtxt = "".join(gt_line(rng, g) + "\n" for g in gts)
        dtxt = "".join(det_line(rng, d) + "\n" for d in dets)
        with open(os.path.join(lab, fid + ".txt"), "w", newline="\n") as f:
            f.write(gtxt)
        with open(os.path.join(pred, fid + ".txt"), "w", newline="\n") as f:
            f.write(dtxt)
        digest.update(("%s\n%s\x00%s\x00" % (fid, gtxt, dtxt)).encode())
    with open(os.path.join(sets, "val.txt"), "w", newline="\n") as f:
        f.write("".join(x + "\n" for x in ids))
    if a.sha256:
        print(digest.hexdigest())


if __name__ == "__main__":
    main()
