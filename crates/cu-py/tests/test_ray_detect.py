"""`python -m cu_kitti.ray_detect` on a local Ray instance of 2 CPUs (one for this module):
byte-identical files to `cu detect`, a broken scan reported while the others are written, and a
killed run that a rerun completes without detecting a frame twice or leaving a partial file."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import needs_sample

import ray  # the extra cu-kitti[ray]; `make test-py` installs it

from cu_kitti import ray_detect


@pytest.fixture(scope="module")
def cluster():
    """A local Ray instance with 2 CPUs, shared by this module's tests; its address lets a
    separate process join it (`--address`)."""
    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING", log_to_driver=False)
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


def files_of(d: Path):
    return sorted(p.name for p in d.iterdir())


def assert_same_files(out: Path, ref: Path, ids):
    assert files_of(out) == sorted(f"{i}.{e}" for i in ids for e in ("txt", "json"))
    for i in ids:
        for e in ("txt", "json"):
            assert (out / f"{i}.{e}").read_bytes() == (ref / f"{i}.{e}").read_bytes(), f"{i}.{e}"


def test_ray_detect_writes_what_cu_detect_writes(cluster, synth, tmp_path, capsys):
    out = tmp_path / "out"
    r = ray_detect.run(synth.root, "val", out, num_workers=2, quiet=True)
    assert (r["detected"], r["failed"], r["skipped"], r["workers"]) == (20, [], 0, 2)
    assert_same_files(out, synth.out, synth.ids)
    printed = capsys.readouterr()
    assert "model: " in printed.err
    assert f"detected 20 of 20 frames (0 failed): {r['boxes']} boxes" in printed.out
    assert "2 in parallel" in printed.out
    # A second run finds every frame done and detects nothing.
    again = ray_detect.run(synth.root, "val", out, num_workers=2, quiet=True)
    assert (again["skipped"], again["detected"]) == (20, 0)
    assert_same_files(out, synth.out, synth.ids)


@needs_sample
def test_ray_detect_on_the_real_frames(cluster, real, tmp_path):
    out = tmp_path / "out"
    r = ray_detect.run(real.root, "val", out, num_workers=2, quiet=True)
    assert (r["detected"], r["failed"]) == (15, [])
    assert_same_files(out, real.out, real.ids)


def link_root(src, dst: Path, n, broken=()):
    """A KITTI root of `n` frames, frame k the synthetic frame k mod 20 (symlinks; the frames in
    `broken` get a scan of 20 bytes instead). Returns its ids and each one's source id."""
    for sub in ("velodyne", "calib", "image_2"):
        (dst / "training" / sub).mkdir(parents=True)
    src_ids = {}
    for k in range(n):
        i, s = f"{k:06d}", src.ids[k % len(src.ids)]
        src_ids[i] = s
        for sub, ext in (("velodyne", "bin"), ("calib", "txt"), ("image_2", "png")):
            f = src.root / "training" / sub / f"{s}.{ext}"
            if sub == "velodyne" and i in broken:
                (dst / "training" / sub / f"{i}.{ext}").write_bytes(b"\0" * 20)
            elif f.exists():
                (dst / "training" / sub / f"{i}.{ext}").symlink_to(f)
    (dst / "ImageSets").mkdir()
    (dst / "ImageSets" / "all.txt").write_text("".join(f"{i}\n" for i in src_ids))
    return src_ids


def assert_same_detections(out: Path, ref: Path, src_ids):
    for i, s in src_ids.items():
        assert (out / f"{i}.txt").read_bytes() == (ref / f"{s}.txt").read_bytes(), i
        got = json.loads((out / f"{i}.json").read_text())
        want = json.loads((ref / f"{s}.json").read_text())
        assert got["frame"] == i and got["detections"] == want["detections"], i


def test_a_broken_scan_is_reported_and_the_others_written(cluster, synth, tmp_path, capsys):
    root = tmp_path / "root"
    src_ids = link_root(synth, root, 6, broken={"000002"})
    (root / "training" / "velodyne" / "000004.bin").unlink()
    out = tmp_path / "out"
    rc = ray_detect.main([str(root), "--split", "all", "--out", str(out), "--num-workers", "2", "-q"])
    err = capsys.readouterr().err
    assert rc == 2
    broken = root / "training" / "velodyne" / "000002.bin"
    assert "cu: error: frame 000002: velodyne scan size 20 is not a multiple of 16 bytes" in err
    assert str(broken) in err
    assert f"cu: error: frame 000004: no velodyne scan: {root / 'training' / 'velodyne' / '000004.bin'}" in err
    ok = {i: s for i, s in src_ids.items() if i not in ("000002", "000004")}
    assert files_of(out) == sorted(f"{i}.{e}" for i in ok for e in ("txt", "json"))
    assert_same_detections(out, synth.out, ok)


def test_a_killed_run_resumes_without_duplicates_or_partial_files(cluster, synth, tmp_path):
    root = tmp_path / "root"
    n = 80
    src_ids = link_root(synth, root, n)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "cu_kitti.ray_detect", str(root), "--split", "all", "--out", str(out),
           "--address", cluster, "--num-workers", "2", "--batch-size", "1", "-q"]
    job = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and job.poll() is None:
            if out.is_dir() and len(list(out.glob("*.txt"))) >= 5:
                break
            time.sleep(0.02)
        assert job.poll() is None, f"the run ended before it was killed: {job.communicate()}"
        os.killpg(job.pid, signal.SIGKILL)
    finally:
        if job.poll() is None:
            os.killpg(job.pid, signal.SIGKILL)
        job.wait()
    # The killed driver's actors go with it; wait until nothing more is written.
    last, still = None, 0
    while still < 3:
        now = files_of(out)
        still = still + 1 if now == last else 0
        last = now
        time.sleep(1)
    done = {p.stem for p in out.glob("*.txt")} & {p.stem for p in out.glob("*.json")}
    assert 5 <= len(done) < n, f"killed midway: {len(done)} of {n} frames done"
    # What a write killed before its rename leaves: a temporary file (removed by the rerun).
    (out / ".000070.txt.tmp.4242.7.0").write_bytes(b"partial")
    r = ray_detect.run(root, "all", out, num_workers=2, batch_size=4, quiet=True)
    assert r["skipped"] == len(done), "frames already done are not detected again"
    assert (r["detected"], r["failed"]) == (n - len(done), [])
    assert files_of(out) == sorted(f"{i}.{e}" for i in src_ids for e in ("txt", "json")), \
        "one result and one sidecar per frame, no temporary file"
    assert_same_detections(out, synth.out, src_ids)
