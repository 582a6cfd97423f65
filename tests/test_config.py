from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Literal

import pytest

from wbvla_cli import config
from wbvla_cli.errors import ConfigError


@dataclass(frozen=True)
class Inner:
    lo: float = 0.0
    hi: float = 1.0

    def validate(self) -> None:
        config.require(self.lo <= self.hi, "lo above hi")


@dataclass(frozen=True)
class Cfg:
    steps: int = 10
    lr: float = 1e-3
    name: str = "a"
    mode: Literal["x", "y"] = "x"
    flag: bool = False
    dims: tuple[int, ...] = (1, 2)
    inner: Inner = Inner()
    path: str | None = None


def test_layers_override_in_order(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("steps: 20\nlr: 0.5\ninner: {hi: 4}\n")
    cfg = config.build(Cfg, config.load_file(f), {"steps": 30, "lr": None})
    assert cfg.steps == 30 and cfg.lr == 0.5 and cfg.inner == Inner(0.0, 4.0)


def test_json_file_and_coercion(tmp_path):
    f = tmp_path / "c.json"
    f.write_text(json.dumps({"dims": [3, 4, 5], "flag": "true", "mode": "y"}))
    cfg = config.build(Cfg, config.load_file(f))
    assert cfg.dims == (3, 4, 5) and cfg.flag is True and cfg.mode == "y"


@pytest.mark.parametrize(
    "layer, fragment",
    [
        ({"stpes": 3}, "did you mean 'steps'"),
        ({"steps": 1.5}, "expected an integer"),
        ({"steps": True}, "expected an integer"),
        ({"mode": "z"}, "not one of"),
        ({"inner": {"lo": 2, "hi": 1}}, "lo above hi"),
        ({"inner": {"mid": 1}}, "inner.mid"),
        ({"lr": "fast"}, "expected a number"),
    ],
)
def test_bad_values_are_config_errors(layer, fragment):
    with pytest.raises(ConfigError, match=fragment):
        config.build(Cfg, layer)


def test_bad_files(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        config.load_file(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("steps: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        config.load_file(bad)
    lst = tmp_path / "list.json"
    lst.write_text("[1, 2]")
    with pytest.raises(ConfigError, match="mapping"):
        config.load_file(lst)


def test_to_dict_round_trip():
    cfg = Cfg(dims=(7,), inner=Inner(0.1, 0.2))
    assert config.build(Cfg, config.to_dict(cfg)) == cfg
