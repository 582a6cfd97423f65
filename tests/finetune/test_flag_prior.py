"""--flag-prior (eval-sim, serve): the run-time prior on the locomotion flags is parsed once, refused where
no finetune run decodes it, reaches the policy that eval-sim drives and the handshake that serve sends, and
changes what the robot is commanded (the decision rule itself: tests/finetune/test_finetune.py)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import assert_one_line_error, cart_episode, run_cli_here
from wbvla_cli.errors import ConfigError
from wbvla_cli.finetune.policy import parse_flag_prior


@pytest.mark.parametrize(("text", "want"), [("3.0:first", (3.0, "first")), ("2", (2.0, "always")),
                                            ("1.4:onset", (1.4, "onset")), (" 0 ", (0.0, "always"))])  # fmt: skip
def test_a_prior_is_a_bias_and_a_mode(text, want):
    assert parse_flag_prior(text) == want


@pytest.mark.parametrize(("text", "message"), [("high", "B must be a number"), ("1.4:late", "got 'late'"),
                                               ("-1", "in [0, 20]"), ("nan", "in [0, 20]"), ("25:first", "in [0, 20]")])  # fmt: skip
def test_a_bad_prior_names_the_problem(text, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        parse_flag_prior(text)


def test_eval_sim_refuses_a_bad_prior_or_one_no_finetune_run_decodes(tmp_path):
    root = tmp_path / "runs"
    for args, message in (
        (["--metric", "tasks", "--flag-prior", "high"], "B must be a number"),
        (["--metric", "tasks", "--policy", "scripted", "--flag-prior", "3.0:first"], "--policy scripted is not one"),
        (["--metric", "tasks", "--policy", "zmq:tcp://127.0.0.1:1", "--flag-prior", "3"], "give --flag-prior to serve"),
        (["--metric", "accuracy", "--flag-prior", "3"], "--metric tasks"),
    ):  # fmt: skip
        p = run_cli_here("eval-sim", *args, "--runs-root", str(root))
        assert_one_line_error(p, message)
    p = run_cli_here("serve", "--role", "robot", "--sim", "cart-pushing", "--flag-prior", "3")
    assert_one_line_error(p, "--flag-prior goes with --role vla")
    assert not root.exists()


def test_the_prior_reaches_the_policy_and_changes_its_commands(lora_run):
    """policies.make (what eval-sim calls per task) decodes with the prior; B = 20 moves on any axis whose
    moving probability is above exp(-20) times standing's, so its first ticks command a move on every axis,
    more moves than the argmax of the same weights, while the arms (regression) are the same to the bit."""
    from wbvla_cli import tasks
    from wbvla_cli.robots import registry
    from wbvla_cli.serve.server import metadata
    from wbvla_cli.tasks import policies

    robot, task = registry.get("x2"), tasks.get("cart-pushing")

    plain = policies.make(lora_run["run_dir"], task, robot)
    biased = policies.make(lora_run["run_dir"], task, robot, flag_prior="20")
    assert (plain.flag_bias, biased.flag_bias, biased.flag_bias_mode) == (0.0, 20.0, "always")
    want = {"flag_prior": 20.0, "flag_prior_mode": "always", "ensemble": plain.m}
    assert metadata(biased)["decoding"] == want
    assert metadata(plain)["decoding"]["flag_prior"] == 0.0
    (_, a), (_, b) = cart_episode(plain, 0.3), cart_episode(biased, 0.3)
    assert len(a) == len(b) >= 2
    np.testing.assert_array_equal(a[0, :14], b[0, :14])  # the first tick's arm targets: the prior leaves them
    fa, fb = a[:, 16:19], b[:, 16:19]  # the flags s_x, s_y, s_psi of every tick
    assert np.all(fb != 0) and np.count_nonzero(fb) > np.count_nonzero(fa)  # the prior moves every axis
