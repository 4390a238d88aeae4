#!/usr/bin/env python3
"""Scans/s of `cu detect` against `python -m cu_kitti.ray_detect` with 1 and 2 workers, in one run
on this machine (not in `make test`), and what one worker needs: its model load time and memory.

    .venv/bin/python scripts/bench_ray_detect.py [--frames 200] [--cpus 2] [--root ROOT --split S]

Without --root it synthesises `--frames` frames with `cu synth` and detects all of them. `cu
detect` runs with as many frames in parallel as --cpus; the Ray instance is local with --cpus
CPUs. Each figure is the detection phase's (from the first scan to the last result written: for
`cu detect` its own summary's ms/frame, for ray_detect its actors' start and model load
included; Ray's own start is printed apart), and end to end (the whole command).
The cu binary is $CU, else $CARGO_TARGET_DIR/release/cu.
"""

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def cu_binary() -> Path:
    if os.environ.get("CU"):
        return Path(os.environ["CU"])
    return Path(os.environ.get("CARGO_TARGET_DIR", Path.home() / ".cache" / "cu" / "target")) / "release" / "cu"


def rss_mb(field="VmRSS"):
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    return float("nan")


def probe_worker(paths, n=10):
    """In a fresh process (a Ray actor): model load time, resident memory before and after the
    load and the peak after detecting `n` scans."""
    from cu_kitti import ray_detect  # noqa: F401  (what an actor imports)
    import pyarrow  # noqa: F401

    before = rss_mb()
    t = time.perf_counter()
    import cu_kitti

    det = cu_kitti.Detector()
    load = time.perf_counter() - t
    loaded = rss_mb()
    out = tempfile.mkdtemp()
    for p in paths[:n]:
        det.write(p, out, data=Path(p).read_bytes())
    return {"load_s": load, "rss_before_mb": before, "rss_loaded_mb": loaded, "peak_mb": rss_mb("VmHWM")}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--cpus", type=int, default=2)
    ap.add_argument("--root")
    ap.add_argument("--split", default="all")
    a = ap.parse_args()
    cu = cu_binary()
    work = Path(tempfile.mkdtemp(prefix="bench-ray-detect-"))
    if a.root:
        root, split = Path(a.root).resolve(), a.split
    else:
        root, split = work / "synth", "all"
        subprocess.run([cu, "synth", "--out", root, "--frames", str(a.frames), "--seed", "1"], check=True,
                       capture_output=True)
        ids = sorted(p.stem for p in (root / "training" / "velodyne").glob("*.bin"))
        (root / "ImageSets" / "all.txt").write_text("".join(f"{i}\n" for i in ids))
    import cu_kitti._native as native

    frames = native.split_frames(str(root), split)
    scans = [os.fspath(f[1]) for f in frames]
    n = len(scans)
    mb = sum(Path(s).stat().st_size for s in scans) / n / 1e6
    print(f"{n} scans of {root} ({mb:.2f} MB a scan), {a.cpus} CPUs (machine: {os.cpu_count()} cores)")

    # cu detect, with its own summary line's per-frame wall time.
    t = time.perf_counter()
    p = subprocess.run([cu, "detect", *scans, "--out", work / "cu", "--quiet", "--jobs", str(a.cpus)],
                       check=True, capture_output=True, text=True)
    cu_wall = time.perf_counter() - t
    m = re.search(r"detected \d+ of \d+ frames \(0 failed\): \d+ boxes, ([0-9.]+) ms/frame", p.stdout)
    if m is None:
        sys.exit(f"unexpected cu detect output: {p.stdout}")
    cu_rate = 1e3 / float(m.group(1))
    print(f"cu detect --jobs {a.cpus}: {cu_rate:.1f} scans/s detecting, {n / cu_wall:.1f} scans/s end to end ({cu_wall:.1f} s)")

    import ray

    from cu_kitti import ray_detect

    t = time.perf_counter()
    ray.init(num_cpus=a.cpus, include_dashboard=False, logging_level="WARNING", log_to_driver=False)
    print(f"ray.init (local, {a.cpus} CPUs): {time.perf_counter() - t:.1f} s")
    rates = {}
    try:
        probe = ray.get(ray.remote(num_cpus=1)(probe_worker).remote(scans))
        for w in (1, 2):
            out = work / f"ray{w}"
            r = ray_detect.run(root, split, out, num_workers=w, quiet=True)
            assert r["detected"] == n and not r["failed"], r
            for s in scans:
                i = Path(s).stem
                assert (out / f"{i}.txt").read_bytes() == (work / "cu" / f"{i}.txt").read_bytes(), i
            rates[w] = (n / r["detect_seconds"], n / r["seconds"])
            print(f"ray_detect --num-workers {w}: {rates[w][0]:.1f} scans/s detecting, "
                  f"{rates[w][1]:.1f} scans/s end to end ({r['seconds']:.1f} s, Ray already started)")
    finally:
        ray.shutdown()
    for w in (1, 2):
        print(f"ratio ray_detect {w} worker(s) / cu detect: {rates[w][0] / cu_rate:.2f} detecting, "
              f"{rates[w][1] * cu_wall / n:.2f} end to end")
    print(f"one worker (a Ray actor): model load {probe['load_s']:.2f} s; resident memory "
          f"{probe['rss_before_mb']:.0f} MB before the load (Ray worker, pyarrow), "
          f"{probe['rss_loaded_mb']:.0f} MB loaded, peak {probe['peak_mb']:.0f} MB after 10 scans")
    print(json.dumps({"scans": n, "cu_detect": cu_rate, "ray": rates, "worker": probe}))


if __name__ == "__main__":
    main()
