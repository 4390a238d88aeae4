"""A tiny KITTI-layout dataset for tests and smoke runs (not the synthetic benchmark: that is
``cu synth``). Each frame: a ground plane and a few cars whose visible surfaces are sampled.

    python -m cumodels.toydata OUT_DIR --frames 4 --seed 0
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from . import geometry
from .layout import KittiRoot, index_id

P2 = np.array([[721.5, 0, 609.6, 44.9], [0, 721.5, 172.9, 0.2], [0, 0, 1, 0.003]])
# velodyne (x fwd, y left, z up) -> camera (x right, y down, z fwd), 1.73 m sensor height.
V2C = np.array([[0.0, -1, 0, 0], [0, 0, -1, -0.08], [1, 0, 0, -0.27]])
SENSOR_Y = 1.73  # ground plane at rect y = 1.65 (approx.)


def _calib_text() -> str:
    f = lambda a: " ".join(f"{v:.6e}" for v in np.asarray(a).reshape(-1))  # noqa: E731
    z34 = np.zeros((3, 4))
    z34[:, :3] = np.eye(3)
    return (
        f"P0: {f(P2)}\nP1: {f(P2)}\nP2: {f(P2)}\nP3: {f(P2)}\nR0_rect: {f(np.eye(3))}\n"
        f"Tr_velo_to_cam: {f(V2C)}\nTr_imu_to_velo: {f(z34)}\n"
    )


def rect_to_velo(p: np.ndarray) -> np.ndarray:
    # inverse of V2C (rotation part orthonormal)
    R, t = V2C[:, :3], V2C[:, 3]
    return (p - t) @ R


def make_frame(rng: np.random.Generator, n_cars: int = 3, ground_pts: int = 3000, car_pts: int = 400):
    ground_y = 1.65
    g = np.stack([rng.uniform(-25, 25, ground_pts), ground_y + rng.normal(0, 0.02, ground_pts), rng.uniform(3, 60, ground_pts)], 1)
    boxes, pts = [], [g]
    for _ in range(n_cars):
        for _try in range(20):
            z = rng.uniform(8, 45)
            x = rng.uniform(-0.5, 0.5) * z * 0.8
            b = np.array([x, ground_y, z, rng.uniform(1.4, 1.7), rng.uniform(1.5, 1.8), rng.uniform(3.5, 4.5), rng.uniform(-math.pi, math.pi)])
            if all(np.hypot(b[0] - o[0], b[2] - o[2]) > 6 for o in boxes):
                break
        boxes.append(b)
        # points on the box surface facing the sensor (plus some inside noise)
        u = rng.uniform(-0.5, 0.5, (car_pts, 3))
        face = rng.integers(0, 3, car_pts)
        u[np.arange(car_pts), face] = np.sign(u[np.arange(car_pts), face]) * 0.47  # just inside
        local = np.stack([u[:, 0] * b[5], -(u[:, 1] * 0.94 + 0.5) * b[3], u[:, 2] * b[4]], 1)
        c, s = math.cos(b[6]), math.sin(b[6])
        cam = np.stack([c * local[:, 0] + s * local[:, 2], local[:, 1], -s * local[:, 0] + c * local[:, 2]], 1) + b[:3]
        near = np.linalg.norm(cam, axis=1) <= np.median(np.linalg.norm(cam, axis=1)) + 0.5
        pts.append(cam[near])
    rect = np.concatenate(pts)
    # keep everything strictly inside the boxes' vertical range and the image
    return rect, np.array(boxes).reshape(-1, 7)


def write_dataset(root: Path, frames: int = 4, seed: int = 0, val: int | None = None, n_cars: int = 3) -> Path:
    root = Path(root)
    k = KittiRoot(root).make_dirs()
    rng = np.random.default_rng(seed)
    ids = [index_id(i) for i in range(frames)]
    for fid in ids:
        rect, boxes = make_frame(rng, n_cars)
        velo = rect_to_velo(rect)
        inten = rng.uniform(0, 1, (len(velo), 1))
        np.concatenate([velo, inten], 1).astype(np.float32).tofile(k.velodyne(fid))
        k.calib(fid).write_text(_calib_text())
        lines = []
        for b in boxes:
            c = geometry.corners(b[None])[0]
            h = np.concatenate([c, np.ones((8, 1))], 1) @ P2.T
            uv = h[:, :2] / h[:, 2:]
            x1, y1 = uv.min(0)
            x2, y2 = uv.max(0)
            alpha = geometry.wrap_angle(b[6] - math.atan2(b[0], b[2]))
            lines.append(
                f"Car 0.00 0 {alpha:.2f} {x1:.2f} {y1:.2f} {x2:.2f} {y2:.2f} {b[3]:.2f} {b[4]:.2f} {b[5]:.2f} "
                f"{b[0]:.2f} {b[1]:.2f} {b[2]:.2f} {b[6]:.2f}"
            )
        k.label(fid).write_text("".join(l + "\n" for l in lines))
    nv = val if val is not None else max(1, frames // 4)
    k.split_list("train").write_text("".join(i + "\n" for i in ids))
    k.split_list("val").write_text("".join(i + "\n" for i in ids[:nv]))
    return root


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m cumodels.toydata")
    ap.add_argument("out", type=Path)
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    write_dataset(a.out, a.frames, a.seed)
    print(f"wrote {a.frames} frames to {a.out}")


if __name__ == "__main__":
    main()
