"""The Python layout helper names the same files as cu-core's ``KittiRoot``."""

import re
from pathlib import Path

from cumodels import layout
from cumodels.layout import KittiRoot

RUST = Path(__file__).resolve().parents[2] / "crates" / "cu-core" / "src" / "layout.rs"


def test_directory_names_match_the_rust_constants():
    consts = dict(re.findall(r'pub const (\w+): &str = "([^"]+)";', RUST.read_text()))
    names = ("TRAINING_DIR", "VELODYNE_DIR", "CALIB_DIR", "LABEL_DIR", "IMAGE_DIR", "SPLITS_DIR")
    assert set(names) <= set(consts), consts
    for n in names:
        assert getattr(layout, n) == consts[n], n


def test_frame_files_follow_the_layout(tmp_path):
    k = KittiRoot(tmp_path)
    assert k.velodyne("000042") == tmp_path / "training/velodyne/000042.bin"
    assert k.calib("000042") == tmp_path / "training/calib/000042.txt"
    assert k.label("000042") == tmp_path / "training/label_2/000042.txt"
    assert k.image("000042") == tmp_path / "training/image_2/000042.png"
    assert k.split_list("val") == tmp_path / "ImageSets/val.txt"
    assert layout.index_id(42) == "000042"


def test_splits_resolve_and_a_missing_one_is_named(tmp_path):
    k = KittiRoot(tmp_path).make_dirs()
    k.split_list("val").write_text("000001\n\n000002\n")
    assert k.read_split("val") == ["000001", "000002"]
    own = tmp_path / "mine.txt"
    own.write_text("000003\n")
    assert k.read_split(str(own)) == ["000003"]
    try:
        k.read_split("test")
    except FileNotFoundError as e:
        assert "ImageSets/test.txt" in str(e)
    else:
        raise AssertionError("a missing split was read")
