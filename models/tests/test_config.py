"""The typed network config: the schema's errors name the file and the key, the rules across keys
hold, and a config read and written again is the same JSON, key order included (what run
directories and bundles record)."""
import dataclasses
import json
from pathlib import Path

import pytest

from cumodels import config as C
from cumodels.config import ConfigError, load_config, replace

MODELS = Path(__file__).resolve().parents[1]


def _write(path: Path, obj: dict) -> Path:
    path.write_text(json.dumps(obj))
    return path


def test_errors_name_the_file_and_the_key(tmp_path):
    p = _write(tmp_path / "typo.json", {"base": "lite8k", "rcnn": {"reg_roi_sise": True}})
    with pytest.raises(ConfigError, match=r"typo\.json: rcnn: unknown key 'reg_roi_sise' \(did you mean 'reg_roi_size'\?\)"):
        load_config(str(p))
    p = _write(tmp_path / "mistyped.json", {"base": "lite", "points": {"num_points": "8192"}})
    with pytest.raises(ConfigError, match=r'mistyped\.json: points\.num_points: expected int, got "8192"'):
        load_config(str(p))
    p = _write(tmp_path / "sa.json", {"base": "lite", "rpn": {"sa": [{"npoint": 8, "radius": [1.0], "nsample": [4]}]}})
    with pytest.raises(ConfigError, match=r"sa\.json: rpn\.sa\[0\]: missing key 'mlps'"):
        load_config(str(p))
    whole = load_config("lite").to_dict()
    del whole["train"]
    p = _write(tmp_path / "short.json", whole)
    with pytest.raises(ConfigError, match=r"short\.json: missing key 'train'"):
        load_config(str(p))
    # a rule across keys, in the merged config: named with the file and its base chain
    p = _write(tmp_path / "grow.json", {"base": "lite8k", "points": {"num_points": 512}})
    with pytest.raises(ConfigError, match=r"grow\.json \(base lite8k\.json <- lite\.json\): rpn\.sa\[0\]\.npoint: 1024 > "):
        load_config(str(p))
    p = _write(tmp_path / "nobase.json", {"base": "no-such-config"})
    with pytest.raises(ConfigError, match=r"nobase\.json: base: no config 'no-such-config'"):
        load_config(str(p))
    with pytest.raises(ConfigError, match=r"run/config\.json: rcnn\.nms_thresh: expected float"):
        load_config({**load_config("lite").to_dict(), "rcnn": {**load_config("lite").to_dict()["rcnn"],
                                                               "nms_thresh": "0.1"}}, "run/config.json")


def test_a_config_is_frozen_and_typed():
    cfg = load_config("lite8k-roisize")
    assert cfg.points.num_points == 8192 and cfg.rcnn.reg_roi_size is True and cfg.rpn.sa[0].radius == (0.8,)
    assert cfg.rcnn.sa[-1].npoint == -1 and cfg.rcnn.sa[-1].radius is None and cfg.train.rcnn.lr == 0.002
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.points.num_points = 4  # type: ignore[misc]
    assert load_config("lite8k").rcnn.reg_roi_size is False  # the default of a key lite never had
    assert replace(cfg, {"points.num_points": 4096, "rpn.sa.0.npoint": 512}).rpn.sa[0].npoint == 512


@pytest.mark.parametrize("name", sorted(p.stem for p in (MODELS / "configs").glob("*.json")))
def test_every_config_file_writes_back_as_it_was_read(name):
    """``to_dict`` is the merged file, key for key and in its order (optional keys only where the
    files have them): config.json and model.json stay the same bytes."""
    raw, _ = C._read(C.config_path(name), ())
    assert json.dumps(load_config(name).to_dict(), indent=2) == json.dumps(raw, indent=2)


@pytest.mark.parametrize("bundle", sorted(p.parent.name for p in MODELS.glob("*/model.json")))
def test_every_committed_bundles_config_writes_back_as_it_was_read(bundle):
    raw = json.loads((MODELS / bundle / "model.json").read_text())["config"]
    assert json.dumps(load_config(raw).to_dict(), indent=2) == json.dumps(raw, indent=2)


def test_a_config_without_final_max_boxes_reads_as_100_and_writes_it_last():
    """Configs written before the key: every one used 100 (``export --migrate`` adds it the same way)."""
    raw = load_config("lite").to_dict()
    del raw["rcnn"]["final_max_boxes"]
    d = load_config(raw).to_dict()
    assert list(d["rcnn"])[-1] == "final_max_boxes" and d["rcnn"]["final_max_boxes"] == 100
