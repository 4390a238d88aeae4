"""The KITTI object layout, the one helper of the Python side (it mirrors ``KittiRoot`` of
``crates/cu-core/src/layout.rs``; ``tests/test_layout.py`` compares the two)::

    ROOT/training/velodyne/<id>.bin   scans
    ROOT/training/calib/<id>.txt      calibrations
    ROOT/training/label_2/<id>.txt    labels
    ROOT/training/image_2/<id>.png    images (optional)
    ROOT/ImageSets/<split>.txt        split lists
"""

from __future__ import annotations

from pathlib import Path

TRAINING_DIR = "training"
VELODYNE_DIR = "velodyne"
CALIB_DIR = "calib"
LABEL_DIR = "label_2"
IMAGE_DIR = "image_2"
SPLITS_DIR = "ImageSets"


def index_id(index: int) -> str:
    """The id of the ``index``-th frame of a generated dataset (``000042``)."""
    return f"{index:06d}"


class KittiRoot:
    """The files of a KITTI object root; building one touches no file."""

    def __init__(self, root):
        self.root = Path(root)

    @property
    def training_dir(self) -> Path:
        return self.root / TRAINING_DIR

    @property
    def velodyne_dir(self) -> Path:
        return self.training_dir / VELODYNE_DIR

    @property
    def calib_dir(self) -> Path:
        return self.training_dir / CALIB_DIR

    @property
    def label_dir(self) -> Path:
        return self.training_dir / LABEL_DIR

    @property
    def image_dir(self) -> Path:
        return self.training_dir / IMAGE_DIR

    @property
    def splits_dir(self) -> Path:
        return self.root / SPLITS_DIR

    def velodyne(self, fid: str) -> Path:
        return self.velodyne_dir / f"{fid}.bin"

    def calib(self, fid: str) -> Path:
        return self.calib_dir / f"{fid}.txt"

    def label(self, fid: str) -> Path:
        return self.label_dir / f"{fid}.txt"

    def image(self, fid: str) -> Path:
        return self.image_dir / f"{fid}.png"

    def split_list(self, name: str) -> Path:
        """``ROOT/ImageSets/<name>.txt``."""
        return self.splits_dir / f"{name}.txt"

    def resolve_split(self, split: str) -> Path:
        """``split`` itself when it is an existing file, else ``ROOT/ImageSets/<split>.txt``."""
        p = Path(split)
        return p if p.is_file() else self.split_list(split)

    def read_split(self, split: str) -> list[str]:
        """The ids of a split; ``FileNotFoundError`` naming the list when there is none."""
        sp = self.resolve_split(split)
        if not sp.is_file():
            raise FileNotFoundError(f"split {split!r} not found: neither a file nor this list: {sp}")
        return [l.strip() for l in sp.read_text().splitlines() if l.strip()]

    def make_dirs(self, image: bool = False) -> "KittiRoot":
        """Creates the velodyne, calib, label and split directories (and image_2 with ``image``)."""
        dirs = [self.velodyne_dir, self.calib_dir, self.label_dir, self.splits_dir]
        if image:
            dirs.append(self.image_dir)
        for d in dirs:
            d.mkdir(parents=True, exist_ok=True)
        return self
