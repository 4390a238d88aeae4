"""Shared data of the detection tests: synthetic frames from `cu synth` and `cu detect`'s outputs
on them and on the real KITTI sample beside the clone (../shared/kitti-sample or
$CU_KITTI_SAMPLE; a visible skip without it, an error under CU_REQUIRE_SHARED=1)."""

import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]
KITTI_SAMPLE = Path(os.environ.get("CU_KITTI_SAMPLE", REPO.parent / "shared" / "kitti-sample"))
HAVE_SAMPLE = (KITTI_SAMPLE / "training" / "velodyne").is_dir()
# `make test` sets CU_REQUIRE_SHARED=1 under CI (.ci/run): there a missing sample fails the run.
if os.environ.get("CU_REQUIRE_SHARED") == "1" and not HAVE_SAMPLE:
    raise RuntimeError(f"CU_REQUIRE_SHARED=1 but the KITTI sample is missing: {KITTI_SAMPLE}")
needs_sample = pytest.mark.skipif(not HAVE_SAMPLE, reason=f"needs ../shared/kitti-sample ({KITTI_SAMPLE} is not there)")


def cu_binary() -> Path:
    """$CU, else $CARGO_TARGET_DIR/debug/cu (`make test-py` sets CU to its release build)."""
    if os.environ.get("CU"):
        return Path(os.environ["CU"])
    target = Path(os.environ.get("CARGO_TARGET_DIR", Path.home() / ".cache" / "cu" / "target"))
    return target / "debug" / "cu"


def cu(*args):
    exe = cu_binary()
    assert exe.is_file(), f"cu binary not found at {exe}: build it (cargo build -p cu-cli) or set CU"
    return subprocess.run([str(exe), *map(str, args)], check=True, capture_output=True, text=True)


class Frames:
    """A KITTI root's split and `cu detect`'s outputs of its scans (`out/<id>.txt|json`)."""

    def __init__(self, root: Path, split: str, out: Path):
        self.root, self.split, self.out = root, split, out
        self.ids = (root / "ImageSets" / f"{split}.txt").read_text().split()

    def velodyne(self, i):
        return self.root / "training" / "velodyne" / f"{i}.bin"

    def calib(self, i):
        return self.root / "training" / "calib" / f"{i}.txt"


def detect_with_cu(root: Path, split: str, out: Path) -> Frames:
    f = Frames(root, split, out)
    cu("detect", *[f.velodyne(i) for i in f.ids], "--out", out, "--quiet")
    return f


@pytest.fixture(scope="session")
def synth(tmp_path_factory) -> Frames:
    """20 synthetic frames (the val split of `cu synth --frames 40 --seed 1`) and `cu detect`'s
    outputs on them."""
    base = tmp_path_factory.mktemp("synth")
    root = base / "root"
    cu("synth", "--out", root, "--frames", 40, "--seed", 1)
    f = detect_with_cu(root, "val", base / "cu-detect")
    assert len(f.ids) == 20, f.ids
    return f


@pytest.fixture(scope="session")
def real(tmp_path_factory) -> Frames:
    """The 15 real KITTI val frames of ../shared/kitti-sample and `cu detect`'s outputs on them."""
    if not HAVE_SAMPLE:
        pytest.skip(f"needs ../shared/kitti-sample ({KITTI_SAMPLE} is not there)")
    f = detect_with_cu(KITTI_SAMPLE.resolve(), "val", tmp_path_factory.mktemp("real") / "cu-detect")
    assert len(f.ids) == 15, f.ids
    return f
