"""Model / training config: JSON round trip, defaults, bad input naming the file."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dft_bench.model.config import Config, ModelConfig, TrainConfig, config_from_dict, read_config
from dft_data.augment.config import AugmentConfig
from dft_data.errors import DftInputError


def test_round_trip_through_json(tmp_path: Path) -> None:
    cfg = Config(ModelConfig(num_keypoints=512, guidance=False, cost_channels=(32, 16)), TrainConfig(steps=7))
    path = tmp_path / "c.json"
    path.write_text(json.dumps(cfg.to_dict()))
    back = read_config(path)
    assert back == cfg
    assert back.model.cost_channels == (32, 16) and back.model.guidance is False


def test_missing_keys_take_defaults() -> None:
    cfg = config_from_dict({"train": {"steps": 3}})
    assert cfg.train.steps == 3 and cfg.model == ModelConfig()


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"model": {"num_keypoint": 5}}, "unknown key"),
        ({"model": {"guidance": 1}}, "true or false"),
        ({"train": {"steps": 2.5}}, "integer"),
        ({"model": {"cost_channels": 4}}, "list"),
        ({"model": {"input_points": 10}}, "input_points"),
        ({"train": {"device": "tpu"}}, "device"),
        ({"model": {"backbone": {"name": "pvrcnn"}}}, "backbone"),
        ({"model": {"fov_deg": -10.0}}, "fov_deg"),
    ],
)
def test_bad_config_names_the_file(tmp_path: Path, data: dict, message: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(DftInputError, match=message) as e:
        read_config(path)
    assert str(path) in str(e.value)


def test_invalid_json_names_the_line(tmp_path: Path) -> None:
    path = tmp_path / "bad.json"
    path.write_text('{\n "model": {\n  "guidance": tru\n }\n}\n')
    with pytest.raises(DftInputError) as e:
        read_config(path)
    assert e.value.line == 3


WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "dft_bench" / "weights"
SHIPPED = sorted(WEIGHTS_DIR.rglob("*.json"))


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: str(p.relative_to(WEIGHTS_DIR)))
def test_shipped_configs_read(path: Path) -> None:
    """Every config shipped beside the weights reads: the runs' configs as run configs, the augmentation
    configs they name (``{"steps": ...}``) as augmentation configs."""
    data = json.loads(path.read_text(encoding="utf-8"))
    if "steps" in data and "model" not in data:
        assert AugmentConfig.from_dict(data).steps
        return
    cfg = read_config(path)
    if cfg.train.augment_config:
        assert (path.parent / cfg.train.augment_config).is_file()
