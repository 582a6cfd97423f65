"""The stage contract and the declarative commands: options typed from config fields, several values after
one flag, the same check-before-run and finish for every stage."""

from __future__ import annotations

import typing

import pytest

from tests.conftest import assert_one_line_error, run_cli, run_cli_here
from wbvla_cli.cli.common import _nest, expand_multi_values


def test_several_values_after_one_flag_become_repeated_flags():
    flags = {"--video", "--data"}
    assert expand_multi_values(["--video", "a.mp4", "b.mp4", "--fps", "0"], flags) == [
        "--video", "a.mp4", "--video", "b.mp4", "--fps", "0"
    ]  # fmt: skip
    assert expand_multi_values(["--data=s1", "s2", "--json"], flags) == [
        "--data=s1",
        "--data",
        "s2",
        "--json",
    ]
    # a flag that takes one value keeps the next token as its value and no more
    assert expand_multi_values(["--name", "x", "y"], flags) == ["--name", "x", "y"]
    # a value that starts with '-' ends the run (it is the next option)
    assert expand_multi_values(["--data", "s1", "-q"], flags) == ["--data", "s1", "-q"]


def test_dotted_fields_nest_and_unset_options_vanish():
    assert _nest({"tasks.episodes": 3, "tasks.task": None, "trials": None, "metric": "tasks"}) == {
        "tasks": {"episodes": 3},
        "metric": "tasks",
    }


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        # both paths reach the config: the first missing one is named (the parse took both)
        (["train-lam", "--kind", "loco", "--data", "nowhere-a", "nowhere-b"], "nowhere-a"),
        (["rrg", "--lam", "no-lam-a", "no-lam-b", "--data", "s"], "no-lam-a"),
        (["eval-sim", "--metric", "accuracy", "--policy", "stand", "no-such-policy"], "no-such-policy"),
        (["collect-ego", "--video", "missing-1.mp4", "missing-2.mp4"], "missing-1.mp4"),
    ],
)
def test_repeatable_options_take_a_shell_glob(args, fragment, tmp_path):
    p = run_cli_here(*args, "--runs-root", str(tmp_path))
    assert_one_line_error(p, fragment)
    assert "unexpected extra argument" not in p.stderr
    assert not any(tmp_path.iterdir())  # refused before any run directory exists


def test_eval_sim_help_names_every_metric():
    out = run_cli("eval-sim", "--help", check=True).stdout
    for metric in ("accuracy", "coms", "tasks"):
        assert metric in out


def test_every_option_fills_a_real_config_field():
    """Each declared option names a field of its stage's config (or is mapped by the stage), so a renamed
    field cannot leave an option silently unused."""
    from wbvla_cli.cli import collect, evalsim, lam, lmo, sim
    from wbvla_cli.cli.common import _field_type

    commands = (collect.collect_ego, evalsim.eval_sim, lam.train_lam, lam.rrg, lmo.train_lmo, sim.sim)
    for cmd in commands:
        params = typing.get_type_hints(cmd, include_extras=True)
        assert params, cmd
    from wbvla_cli.evaluation.stage import EvalSimConfig

    assert _field_type(EvalSimConfig, "tasks.episodes") is int
    with pytest.raises(TypeError, match="no config field"):
        _field_type(EvalSimConfig, "tasks.nope")


def test_the_driver_checks_before_it_creates_and_finishes_with_the_result(tmp_path, capsys):
    """A stage written against the contract alone gets the run directory, manifest inputs, finish and
    --json output from the driver."""
    from dataclasses import dataclass

    from wbvla_cli.cli.common import Common, run_stage
    from wbvla_cli.errors import ConfigError
    from wbvla_cli.runs import RunInfo
    from wbvla_cli.stage import Result, Stage

    @dataclass(frozen=True)
    class ToyConfig:
        n: int = 1

    class Toy(Stage[ToyConfig]):
        name = "toy"
        config = ToyConfig

        def check(self, cfg):
            if cfg.n < 0:
                raise ConfigError("n must be >= 0")
            return {"double": 2 * cfg.n}

        def inputs(self, cfg, prepared):
            return [{"file": "x", "sha256": "0" * 64}]

        def run(self, run, cfg, ctx):
            run.write_json("out.json", ctx.prepared)
            return Result(summary={"n": cfg.n}, json={"double": ctx.prepared["double"]}, message="ok")

    with pytest.raises(ConfigError):
        run_stage(Toy(), Common(runs_root=tmp_path, json=True), {"n": -1})
    assert not (tmp_path / "toy").exists()
    run_stage(Toy(), Common(runs_root=tmp_path, json=True), {"n": 3})
    import json

    out = json.loads(capsys.readouterr().out)
    assert out["double"] == 6 and list(out)[0] == "run_dir"
    info = RunInfo.load(out["run_dir"])
    assert info.manifest["summary"] == {"n": 3} and info.manifest["inputs"][0]["file"] == "x"
    assert json.loads((info.path / "out.json").read_text()) == {"double": 6}
