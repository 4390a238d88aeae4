"""Batch detection on Ray Data: ``cu detect`` over a KITTI split on one machine or a cluster.

::

    python -m cu_kitti.ray_detect ROOT --split val --out DIR [--address ADDR] [--num-workers N] [--bundle DIR]

The scans (``ROOT/training/velodyne/<id>.bin`` of the split's ids, as ``cu eval --data ROOT``
finds them) are read by Ray Data (``read_binary_files``) and fed by ``map_batches`` to a pool
of actors, each holding one :class:`cu_kitti.Detector` (loaded once, one core). Each frame's
KITTI result ``DIR/<id>.txt`` and sidecar ``DIR/<id>.json`` are written by cu-infer's writer,
as ``cu detect ROOT/training/velodyne/<id>.bin --out DIR`` writes them (byte for byte), each
atomically (a temporary file renamed), so a rerun resumes: frames whose two files are there
are skipped, and temporary files a killed run left are removed first. A frame that fails is
reported with its file (``cu: error: frame <id>: ...``) and the others go on; the exit status
is then 2, as ``cu detect``'s.

``--address`` joins a running cluster (``auto``, or ``HOST:PORT`` of its head; every node
must see ``ROOT`` and ``DIR`` at the same paths); without it a local Ray instance is started.
One output directory takes one run at a time.
"""

from __future__ import annotations

import argparse
import logging
import os
import re
import sys
import time
from pathlib import Path

from . import _native

#: What a killed write leaves: ``.<id>.txt.tmp.<pid>.<thread>.<n>`` (cu-core's write_atomic).
_TEMP = re.compile(r"^\..+\.(txt|json)\.tmp\.\d+\.\d+\.\d+$")


def _err(msg):
    print(msg, file=sys.stderr, flush=True)


class _Bar:
    """A progress bar on stderr like ``cu``'s (``    detect [=====>    ] 12/40 (3s)``), drawn
    only when stderr is a terminal."""

    def __init__(self, total, quiet):
        self.total, self.done, self.start = total, 0, time.monotonic()
        self.on = not quiet and sys.stderr.isatty() and total > 0

    def add(self, n):
        self.done += n
        if not self.on:
            return
        frac = self.done / self.total
        filled = int(40 * frac)
        bar = "=" * filled + (">" if filled < 40 else "") + " " * max(0, 39 - filled)
        el = time.monotonic() - self.start
        eta = el / frac - el if frac > 0 else 0.0
        sys.stderr.write(f"\r{'detect':>10} [{bar}] {self.done}/{self.total} ({eta:.0f}s)")
        sys.stderr.flush()

    def finish(self):
        if self.on:
            sys.stderr.write("\r" + " " * 79 + "\r")
            sys.stderr.flush()


class DetectWorker:
    """A Ray Data actor: one :class:`cu_kitti.Detector`, loaded once; each batch of scans
    (Ray Data's ``bytes`` and ``path`` columns) is detected and written into ``out``. One row
    per scan comes back: ``frame``, ``path``, ``detections``, ``ms`` (time of the frame's
    work) and ``error`` (empty when it was written)."""

    def __init__(self, out, bundle=None, score_threshold=None):
        from .detector import Detector

        self.out = out
        self.det = Detector(bundle, score_threshold)

    def __call__(self, batch):
        import pyarrow as pa

        datas = batch.column("bytes").to_pylist()
        paths = batch.column("path").to_pylist()
        rows = {"frame": [], "path": [], "detections": [], "ms": [], "error": []}
        for data, path in zip(datas, paths):
            t0 = time.perf_counter()
            rows["frame"].append(Path(path).stem)
            rows["path"].append(path)
            try:
                r = self.det.write(path, self.out, data=data)
                rows["detections"].append(r["detections"])
                rows["error"].append("")
            except Exception as e:  # a frame that fails is reported, the others go on
                rows["detections"].append(0)
                rows["error"].append(str(e) or type(e).__name__)
            rows["ms"].append((time.perf_counter() - t0) * 1e3)
        return pa.table(rows)


def remove_temporaries(out: Path) -> int:
    """Removes the temporary files a killed run left in ``out``; returns how many."""
    n = 0
    for p in out.iterdir() if out.is_dir() else ():
        if _TEMP.match(p.name) and p.is_file():
            p.unlink(missing_ok=True)
            n += 1
    return n


def frames_to_detect(frames, out: Path, overwrite=False):
    """Splits ``(id, velodyne, calib)`` frames into those to detect and the number already
    done (both ``<id>.txt`` and ``<id>.json`` in ``out``; the sidecar is written first)."""
    todo, done = [], 0
    for f in frames:
        if not overwrite and (out / f"{f[0]}.txt").is_file() and (out / f"{f[0]}.json").is_file():
            done += 1
        else:
            todo.append(f)
    return todo, done


def run(root, split="val", out="detections", address=None, num_workers=None, bundle=None,
        score_threshold=None, batch_size=4, overwrite=False, quiet=False) -> dict:
    """Detects the split's frames into ``out`` on Ray Data (the command's work; see the module
    docs). Prints the model, per failed frame an error line, and the summary, as ``cu detect``
    does. Returns ``frames``, ``skipped`` (already done), ``detected``, ``failed`` (a list of
    ``(frame, message)``), ``boxes``, ``seconds`` and ``workers``."""
    t_start = time.monotonic()
    if score_threshold is not None and not (0.0 <= float(score_threshold) <= 1.0):
        raise ValueError(f"--score-threshold: must be in [0, 1], got {score_threshold}")
    out = Path(os.path.abspath(os.fspath(out)))
    root = os.path.abspath(os.fspath(root))
    if bundle is not None:
        bundle = os.path.abspath(os.fspath(bundle))
    frames = _native.split_frames(root, split)
    model, note, _ = _native.bundle_info(bundle)
    _err(f"model: {model}")
    if note:
        _err(f"cu: note: {note}")
    out.mkdir(parents=True, exist_ok=True)
    stale = remove_temporaries(out)
    if stale:
        _err(f"removed {stale} temporary file(s) a stopped run left in {out}")
    todo, skipped = frames_to_detect(frames, out, overwrite)
    failed = []
    for f in [f for f in todo if not Path(f[1]).is_file()]:
        failed.append((f[0], f"no velodyne scan: {os.fspath(f[1])}"))
    todo = [f for f in todo if Path(f[1]).is_file()]
    if skipped:
        _err(f"resuming: {skipped} of {len(frames)} frames already done in {out}")
    ok = boxes = 0
    work_ms = 0.0
    workers = 0
    t_detect = time.monotonic()
    if todo:
        try:
            import ray
            import ray.data
        except ImportError:
            raise RuntimeError("ray_detect needs Ray Data: pip install 'cu-kitti[ray]'") from None
        started = False
        if not ray.is_initialized():
            ray.init(address=address, include_dashboard=False, logging_level="WARNING",
                     log_to_driver=False, configure_logging=True)
            started = True
        try:
            cpus = int(ray.cluster_resources().get("CPU", 1))
            workers = max(1, min(num_workers or cpus, len(todo)))
            ctx = ray.data.DataContext.get_current()
            logging.getLogger("ray.data").setLevel(logging.ERROR)  # this bar and summary instead
            ctx.enable_progress_bars = False
            ctx.print_on_execution_start = False
            # Reading is I/O: its tasks take no CPU, so the workers hold every core they asked
            # for; one reader a time feeds 8 workers (a scan is ~2 MB, read in milliseconds).
            ds = ray.data.read_binary_files(
                [os.fspath(f[1]) for f in todo], include_paths=True, num_cpus=0,
                concurrency=-(-workers // 8),
                override_num_blocks=-(-len(todo) // batch_size))
            ds = ds.map_batches(
                DetectWorker, fn_constructor_kwargs={"out": os.fspath(out), "bundle": bundle,
                                                      "score_threshold": score_threshold},
                batch_size=batch_size, batch_format="pyarrow",
                compute=ray.data.ActorPoolStrategy(size=workers), num_cpus=1)
            bar = _Bar(len(todo), quiet)
            t_detect = time.monotonic()
            for batch in ds.iter_batches(batch_size=None, batch_format="pyarrow"):
                for r in batch.to_pylist():
                    if r["error"]:
                        failed.append((r["frame"], r["error"]))
                    else:
                        ok += 1
                        boxes += r["detections"]
                        work_ms += r["ms"]
                bar.add(batch.num_rows)
            bar.finish()
        finally:
            if started:
                ray.shutdown()
    wall = time.monotonic() - t_detect
    for frame, msg in failed:
        _err(f"cu: error: frame {frame}: {msg}")
    n = ok + len(failed)
    print(f"detected {ok} of {n} frames ({len(failed)} failed): {boxes} boxes, "
          f"{wall * 1e3 / max(n, 1):.1f} ms/frame ({work_ms / max(ok, 1):.1f} ms/frame of work, "
          f"{workers} in parallel), results in {out}", flush=True)
    return {"frames": len(frames), "skipped": skipped, "detected": ok, "failed": failed,
            "boxes": boxes, "seconds": time.monotonic() - t_start, "detect_seconds": wall,
            "workers": workers}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m cu_kitti.ray_detect",
        description="cu detect over a KITTI split on Ray Data: results and sidecars as cu detect "
                    "writes them, resuming where a stopped run left off.")
    p.add_argument("root", metavar="ROOT", help="KITTI object root (training/velodyne, training/calib, ImageSets)")
    p.add_argument("--split", default="val", help="split name (ROOT/ImageSets/<SPLIT>.txt) or an id-list file (default: val)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory: <id>.txt (KITTI result) and <id>.json (sidecar)")
    p.add_argument("--address", metavar="ADDR", help="join this Ray cluster (auto, or HOST:PORT of the head); default: start a local one")
    p.add_argument("--num-workers", type=int, metavar="N", help="detector actors, one core each (default: the cluster's CPUs)")
    p.add_argument("--bundle", metavar="DIR", help="model bundle directory (default: the bundle embedded in cu)")
    p.add_argument("--score-threshold", type=float, metavar="T", help="keep detections with score >= T (default: the bundle's)")
    p.add_argument("--batch-size", type=int, default=4, metavar="N", help="scans per batch a worker takes (default: 4)")
    p.add_argument("--overwrite", action="store_true", help="detect frames already done again")
    p.add_argument("-q", "--quiet", action="store_true", help="draw no progress bar")
    a = p.parse_args(argv)
    if a.num_workers is not None and a.num_workers < 1:
        p.error("--num-workers: must be at least 1")
    if a.batch_size < 1:
        p.error("--batch-size: must be at least 1")
    try:
        r = run(a.root, a.split, a.out, a.address, a.num_workers, a.bundle, a.score_threshold,
                a.batch_size, a.overwrite, a.quiet)
    except (ValueError, RuntimeError, OSError) as e:
        _err(f"cu: error: {e}")
        return 2
    return 2 if r["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
