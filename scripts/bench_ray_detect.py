#!/usr/bin/env python3
"""Scans/s of `cu detect` against `python -m cu_kitti.ray_detect` with 1 and 2 workers, in one run
on this machine (not in `make test`), and what one worker needs: its model load time and memory.

    .venv/bin/python scripts/bench_ray_detect.py [--frames 200] [--cpus 2] [--root ROOT --split S]

Without --root it synthesises `--frames` frames with `cu synth` and detects all of them. `cu
detect` runs with as many frames in parallel as --cpus; the Ray instance is local with --cpus
CPUs. Each figure is the detection phase's (from the first scan to the last result written: for
`cu detect` its own summary's ms/frame, for ray_detect its actors' start and model load
included; Ray's own start is printed apart), end to end (the whole command), and in CPU time a
scan (of `cu detect`'s process; of every process of the local Ray instance and this driver), the
figure that holds on a machine other work loads too.
The cu binary is $CU, else $CARGO_TARGET_DIR/release/cu.
"""

import argparse
import json
import os
import re
import shutil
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


def _proc_cpu():
    """CPU seconds (user + system) of every live process, by pid, with its parent's pid."""
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            f = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[int(d)] = (int(f[1]), (int(f[11]) + int(f[12])) / tick)
    return out


class TreeCpu:
    """CPU seconds used by this process and all its descendants (Ray's local processes: GCS,
    raylet, workers) between `start` and `stop`, sampled every 0.2 s in a thread (a process
    that exits between two samples loses at most its last 0.2 s)."""

    def __init__(self):
        import threading

        self.base, self.last, self.names, self.on = {}, {}, {}, False
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _tree(self):
        procs = _proc_cpu()
        me, mine = os.getpid(), {}
        for pid, (ppid, cpu) in procs.items():
            p, seen = pid, 0
            while p not in (0, 1, me) and seen < 64:
                p, seen = procs.get(p, (0, 0))[0], seen + 1
            if p == me and pid != me:
                mine[pid] = cpu
        return mine

    def _note(self, tree):
        for pid, cpu in tree.items():
            self.last[pid] = cpu
            # A Ray worker names itself (`ray::MapWorker(...)`) after it starts: read each time.
            try:
                self.names[pid] = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].decode()
            except OSError:
                pass

    def _run(self):
        while self.on:
            self._note(self._tree())
            time.sleep(0.2)

    def of(self, prefix):
        """CPU seconds of the processes whose command line starts with `prefix`."""
        return sum(c - self.base.get(p, 0.0) for p, c in self.last.items()
                   if self.names.get(p, "").startswith(prefix))

    def start(self):
        self.base = self._tree()
        self.self0 = sum(os.times()[:2])
        self.on = True
        self.thread.start()
        return self

    def stop(self):
        self.on = False
        self.thread.join()
        self._note(self._tree())
        return sum(os.times()[:2]) - self.self0 + sum(c - self.base.get(p, 0.0) for p, c in self.last.items())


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
    c0 = os.times()
    p = subprocess.run([cu, "detect", *scans, "--out", work / "cu", "--quiet", "--jobs", str(a.cpus)],
                       check=True, capture_output=True, text=True)
    cu_wall = time.perf_counter() - t
    c1 = os.times()
    cu_cpu = (c1.children_user - c0.children_user) + (c1.children_system - c0.children_system)
    m = re.search(r"detected \d+ of \d+ frames \(0 failed\): \d+ boxes, ([0-9.]+) ms/frame \(([0-9.]+) ms/frame of work",
                  p.stdout)
    if m is None:
        sys.exit(f"unexpected cu detect output: {p.stdout}")
    cu_rate = 1e3 / float(m.group(1))
    print(f"cu detect --jobs {a.cpus}: {cu_rate:.1f} scans/s detecting, {n / cu_wall:.1f} scans/s end to end "
          f"({cu_wall:.1f} s; {m.group(2)} ms/frame of work; {cu_cpu / n * 1e3:.0f} ms of CPU a scan)")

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
            tree = TreeCpu().start()
            r = ray_detect.run(root, split, out, num_workers=w, quiet=True)
            cpu = tree.stop()
            assert r["detected"] == n and not r["failed"], r
            for s in scans:
                i = Path(s).stem
                assert (out / f"{i}.txt").read_bytes() == (work / "cu" / f"{i}.txt").read_bytes(), i
            actors = tree.of("ray::MapWorker")
            rates[w] = (n / r["detect_seconds"], n / r["seconds"], cpu / n, actors / n)
            print(f"ray_detect --num-workers {w}: {rates[w][0]:.1f} scans/s detecting, "
                  f"{rates[w][1]:.1f} scans/s end to end ({r['seconds']:.1f} s, Ray already started; "
                  f"{cpu / n * 1e3:.0f} ms of CPU a scan, every Ray process included: "
                  f"{actors / n * 1e3:.0f} in the detector actors (their start included), "
                  f"{(cpu - actors) / r['seconds']:.2f} CPUs the rest of Ray and the driver use)")
    finally:
        ray.shutdown()
    for w in (1, 2):
        print(f"ratio ray_detect {w} worker(s) / cu detect: {rates[w][0] / cu_rate:.2f} detecting, "
              f"{rates[w][1] * cu_wall / n:.2f} end to end, {cu_cpu / n / rates[w][2]:.2f} in scans per CPU second")
    print(f"one worker (a Ray actor): model load {probe['load_s']:.2f} s; resident memory "
          f"{probe['rss_before_mb']:.0f} MB before the load (Ray worker, pyarrow), "
          f"{probe['rss_loaded_mb']:.0f} MB loaded, peak {probe['peak_mb']:.0f} MB after 10 scans")
    print(json.dumps({"scans": n, "cu_detect": [cu_rate, n / cu_wall, cu_cpu / n], "ray": rates, "worker": probe}))
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
