"""finetune end to end on tiny demonstrations: LoRA on a pretrained VLA (merged and adapter exports), the
w/o-LAM and no-state ablations, the policy artifact reloaded from its files, temporal ensembling, the policy
driving a task-suite episode, bad input refused in one line without a run directory."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.conftest import (
    FT,
    assert_one_line_error,
    finetune_run,
    one_and_two_processes,
    run_cli,
    run_cli_here,
)


def option_run_and_refusal(demo_store: Path, tmp_path: Path, option: str, good: str, bad: str) -> dict:
    """A tiny --vla none run with ``option good`` (its config.json records the value), and ``option bad``
    refused in one line naming the option, without a run directory; returns the good run's JSON."""
    run = finetune_run(tmp_path, "--vla", "none", "--data", str(demo_store), "--width", "32", "--depth", "1",
                       "--heads", "2", option, good)  # fmt: skip
    key = option.lstrip("-").replace("-", "_")
    assert json.loads((Path(run["run_dir"]) / "config.json").read_text())[key] == float(good)
    root = tmp_path / "bad"
    p = run_cli_here("finetune", "--runs-root", str(root), "--steps", "2", "--vla", "none", "--data",
                     str(demo_store), option, bad)  # fmt: skip
    assert_one_line_error(p, option)
    assert not root.exists()
    return run


def start_cart_episode(pol):
    """Reset the tiny policy for a cart-pushing episode at 64 px; the robot's proprioception at rest."""
    from wbvla_cli.contracts import EpisodeStart, Proprioception

    pol.reset(EpisodeStart("push the cart", pol.robot.name, tuple(pol.meta["action_layout"]["arm"]),
                           np.zeros(14), -np.full(14, 3.0), np.full(14, 3.0), 0.7, 64))  # fmt: skip
    n = len(pol.robot.actuated_joints)
    return Proprioception(np.zeros(n), np.zeros(n), np.array([1.0, 0, 0, 0]), 0.7)


def test_lora_finetune_writes_a_policy_that_reloads_from_its_files(lora_run, vla_run):
    from wbvla_cli.finetune.train import load_policy

    run = Path(lora_run["run_dir"])
    assert lora_run["steps"] == 8 and set(lora_run["val"]) >= {"arm_l1_rad", "flag_accuracy"}
    assert (
        0 < lora_run["trainable_parameters"] < lora_run["parameters"]
    )  # LoRA: the VLA's base weights frozen
    for f in ("policy.json", "policy.safetensors", "tokenizer.json", "val.json", "curves.png", "COMPLETE"):
        assert (run / f).is_file(), f
    meta = json.loads((run / "policy.json").read_text())
    assert meta["format"] == "wbvla-policy" and meta["export"] == "merged" and meta["image_size"] == 64
    assert len(meta["action_layout"]["arm"]) == 14 and meta["action_layout"]["command"][-1] == "h_star"
    assert meta["vla"]["pretrained"] == vla_run
    inputs = json.loads((run / "manifest.json").read_text())["inputs"]
    assert {i.get("role") for i in inputs} == {"demos", "vla"}
    actor, tok, _ = load_policy(run)
    reg, grip, flags, levels = actor(torch.zeros(2, 64, 64, 3, dtype=torch.uint8),
                             torch.from_numpy(tok(["push the cart"] * 2)), torch.zeros(2, 15))  # fmt: skip
    assert reg.shape == (2, 3, 15) and grip.shape == (2, 3, 2) and flags.shape == (2, 3, 3, 3)
    assert levels.shape == (2, 3, 0)  # h* regressed (the default): no level logits
    assert set(lora_run["val"]) >= {"gripper_accuracy", "gripper_switch_accuracy", "height_l1_m"}
    assert meta["gripper_state"] is False and "gripper_joints" not in meta["state_layout"]  # the default
    # merged export: no LoRA layers are left in the saved VLA
    from safetensors import safe_open

    with safe_open(str(run / "policy.safetensors"), "pt") as f:
        assert not any("lora" in k for k in f.keys())


def test_adapter_export_matches_the_merged_weights(vla_run, demo_store, lora_run, tmp_path):
    """The same training, exported as base + LoRA, predicts what the merged export predicts."""
    from wbvla_cli.finetune.train import load_policy

    out = finetune_run(tmp_path, "--vla", vla_run, "--data", str(demo_store), "--export", "adapter")
    run = Path(out["run_dir"])
    from safetensors.numpy import load_file

    lora = load_file(str(run / "lora.safetensors"))
    assert lora and all("lora" in k for k in lora)
    assert max(np.abs(v).max() for k, v in lora.items() if "lora_B" in k) > 0  # trained (B starts at zero)
    a, tok, _ = load_policy(run)
    m, _, _ = load_policy(lora_run["run_dir"])
    x = (torch.from_numpy(np.random.default_rng(0).integers(0, 255, (2, 64, 64, 3), dtype=np.uint8)),
         torch.from_numpy(tok(["push the cart"] * 2)), torch.randn(2, 15))  # fmt: skip
    with torch.no_grad():
        outs_a, outs_m = a(*x), m(*x)
    # the adapter is merged at load: the same weights as the merged export (same seed, same batches)
    assert all(torch.allclose(u, v, atol=1e-6) for u, v in zip(outs_a, outs_m, strict=True))


def test_ablations_run_with_the_same_architecture(demo_store, lora_run, tmp_path):
    none = finetune_run(tmp_path, "--vla", "none", "--data", str(demo_store), "--width", "32", "--depth", "1",
                     "--heads", "2")  # fmt: skip
    assert (
        none["trainable_parameters"] > 0.8 * none["parameters"]
    )  # full finetuning (only the code heads rest)
    meta = json.loads((Path(none["run_dir"]) / "policy.json").read_text())
    assert meta["vla"]["pretrained"] is None and meta["export"] == "full"
    assert meta["arch"]["head_tokens"] == [["mani", 4, 16], ["loco", 4, 16]]  # the pretrained VLA's layout
    nostate = finetune_run(tmp_path, "--vla", "none", "--data", str(demo_store), "--width", "32", "--depth", "1",
                        "--heads", "2", "--no-state")  # fmt: skip
    m2 = json.loads((Path(nostate["run_dir"]) / "policy.json").read_text())
    assert m2["use_state"] is False and m2["state_layout"] is None
    grip = finetune_run(tmp_path, "--vla", "none", "--data", str(demo_store), "--width", "32", "--depth", "1",
                        "--heads", "2", "--gripper-state")  # fmt: skip
    m3 = json.loads((Path(grip["run_dir"]) / "policy.json").read_text())
    assert m3["gripper_state"] is True and m3["state_layout"]["gripper_joints"] == [
        "left_gripper",
        "right_gripper",
    ]
    from wbvla_cli.finetune.train import load_policy

    actor, tok, _ = load_policy(grip["run_dir"])
    assert actor.decoder.state.in_features == 17  # 14 arm joints, 2 gripper joints, the pelvis height


def _predict_at_height(pol, height: float):
    from wbvla_cli.contracts import EpisodeStart, Proprioception, RobotObservation

    j = len(pol.robot.actuated_joints)
    pol.reset(EpisodeStart("push the cart", pol.robot.name, tuple(pol.meta["action_layout"]["arm"]), np.zeros(14),
                           -np.full(14, 3.0), np.full(14, 3.0), 0.74, pol.image_size))  # fmt: skip
    img = np.random.default_rng(0).integers(0, 255, (pol.image_size, pol.image_size, 3), dtype=np.uint8)
    prop = Proprioception(np.zeros(j), np.zeros(j), np.array([1.0, 0, 0, 0]), height)
    return pol.predict(RobotObservation(1.0, img, prop, "push the cart"))[0]


def test_no_height_state_leaves_the_pelvis_height_out_of_s_t(demo_store, lora_run, tmp_path):
    """--no-height-state: the sidecar says so, the decoder reads 14 arm joints and the clock, and what the
    policy predicts no longer depends on the measured pelvis height (with it, the default, it does)."""
    from wbvla_cli.finetune.policy import FinetunedPolicy

    out = finetune_run(tmp_path, "--vla", "none", "--data", str(demo_store), "--width", "32", "--depth", "1",
                       "--heads", "2", "--no-height-state", "--time-state")  # fmt: skip
    meta = json.loads((Path(out["run_dir"]) / "policy.json").read_text())
    assert meta["height_state"] is False and meta["time_state"] is True
    assert "stance_height" not in meta["state_layout"] and "time" in meta["state_layout"]
    pol = FinetunedPolicy.load(out["run_dir"])
    assert pol.actor.decoder.state.in_features == 15  # 14 arm joints and the clock
    np.testing.assert_array_equal(_predict_at_height(pol, 0.74), _predict_at_height(pol, 0.60))
    default = FinetunedPolicy.load(lora_run["run_dir"])
    assert default.meta["height_state"] is True and "stance_height" in default.meta["state_layout"]
    assert not np.array_equal(_predict_at_height(default, 0.74), _predict_at_height(default, 0.60))


def test_temporal_ensembling_averages_the_predictions_for_a_tick(lora_run):
    """Feeding chunk predictions by hand: the executed action is the exp(-m i) average, oldest first."""
    from wbvla_cli.contracts import EpisodeStart
    from wbvla_cli.finetune.policy import FinetunedPolicy

    pol = FinetunedPolicy.load(lora_run["run_dir"])
    start = EpisodeStart("push the cart", pol.robot.name, tuple(pol.meta["action_layout"]["arm"]),
                         np.zeros(14), -np.full(14, 3.0), np.full(14, 3.0), 0.7, 64)  # fmt: skip
    pol.reset(start)
    H = pol.chunk
    fake = iter(
        [(np.full((H, 15), float(k)), np.full((H, 2), g)) for k, g in ((1.0, 0.1), (2.0, 1.0), (3.0, 1.0))]
    )

    def predict(obs):
        r, g = next(fake)
        r[:, 14] = 0.6
        p = np.zeros((H, 3, 3))
        p[..., 1] = 1.0
        return r, g, p

    pol.predict = predict  # type: ignore[method-assign]
    acts = [pol.act(None) for _ in range(3)]  # type: ignore[arg-type]
    arms = [a.arm[0] for a in acts]
    w = np.exp(-pol.m * np.arange(3))
    assert arms[0] == pytest.approx(1.0)
    assert arms[1] == pytest.approx((w[0] * 1 + w[1] * 2) / w[:2].sum())
    assert arms[2] == pytest.approx((w[0] * 1 + w[1] * 2 + w[2] * 3) / w.sum())
    # the gripper closes once the ensembled probability reaches 0.5: the oldest prediction (0.1) weighs most,
    # so not at tick 1 (0.44 at m = 0.5) but at tick 2 (0.54)
    p1, p2 = (0.1 * w[0] + w[1]) / w[:2].sum(), (0.1 * w[0] + w[1] + w[2]) / w.sum()
    assert p1 < 0.5 <= p2
    assert [a.gripper.tolist() for a in acts] == [[0.0, 0.0], [0.0, 0.0], [1.0, 1.0]]
    assert acts[0].command.tolist() == pytest.approx([0.0, 0.0, 0.0, 0.6])  # flags class 1 -> 0; h* in range


def test_the_flags_can_be_ensembled_with_their_own_decay(lora_run):
    """m_flags (examples/ensemble_probe.py M:MF) weighs the flag predictions apart: stand, then walk, predicted
    for one tick: the default decay (the oldest weighs most) stands, a negative one (the newest) walks; the
    arm average keeps m."""
    from wbvla_cli.contracts import EpisodeStart
    from wbvla_cli.finetune.policy import FinetunedPolicy

    pol = FinetunedPolicy.load(lora_run["run_dir"])
    assert pol.m_flags == pol.m  # as shipped the flags share m
    start = EpisodeStart("push the cart", pol.robot.name, tuple(pol.meta["action_layout"]["arm"]),
                         np.zeros(14), -np.full(14, 3.0), np.full(14, 3.0), 0.7, 64)  # fmt: skip
    H = pol.chunk

    def run(m_flags: float):
        pol.m_flags = m_flags
        pol.reset(start)
        fake = iter([1, 2])

        def predict(obs):
            k = next(fake)
            r = np.full((H, 15), float(k))
            r[:, 14] = 0.6
            p = np.zeros((H, 3, 3))
            p[..., 1] = 1.0
            if k == 2:  # the newer prediction: walk forward
                p[:, 0] = (0.0, 0.0, 1.0)
            return r, np.zeros((H, 2)), p

        pol.predict = predict  # type: ignore[method-assign]
        return [pol.act(None) for _ in range(2)][1]  # type: ignore[arg-type]

    w = np.exp(-pol.m * np.arange(2))
    lagging, prompt = run(pol.m), run(-3.0)
    assert lagging.command[0] == 0.0 and prompt.command[0] == 1.0
    assert lagging.arm[0] == pytest.approx(prompt.arm[0]) == pytest.approx((w[0] + 2 * w[1]) / w.sum())


def test_a_flag_bias_takes_a_move_once_its_odds_against_standing_exceed_exp_minus_b(lora_run):
    """flag_bias (eval-sim --flag-prior B[:onset|:first]): stand 0.75, forward 0.24, back 0.01 stands at
    B = 0 (the argmax), walks forward at B = log 4 (0.24 > 0.75 / 4) and still stands at B = log 3 (0.24 < 0.25);
    the other axes (stand 1.0) never move. With onset the bias applies only to an axis that stood, with first
    only before the episode's first executed move."""
    from wbvla_cli.contracts import EpisodeStart
    from wbvla_cli.finetune.policy import FinetunedPolicy

    pol = FinetunedPolicy.load(lora_run["run_dir"])
    assert pol.flag_bias == 0.0  # as shipped: the argmax
    start = EpisodeStart("push the cart", pol.robot.name, tuple(pol.meta["action_layout"]["arm"]),
                         np.zeros(14), -np.full(14, 3.0), np.full(14, 3.0), 0.7, 64)  # fmt: skip
    p = np.zeros((3, 3))
    p[:, 1] = 1.0
    p[0] = (0.01, 0.75, 0.24)
    pol.reset(start)
    r = np.zeros(15)
    r[14] = 0.6
    flags = {}
    for b in (0.0, np.log(3.0), np.log(4.0)):
        pol.flag_bias = float(b)
        flags[round(float(b), 3)] = pol._action(r, np.zeros(2), p).command[:3].tolist()
    assert list(flags.values()) == [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]
    # onset mode: the bias starts a move on a standing axis; an axis that moves keeps the argmax (here: stops)
    pol.flag_bias, pol.flag_bias_mode = float(np.log(4.0)), "onset"
    pol.moving = np.array([False, False, False])
    assert pol._action(r, np.zeros(2), p).command[0] == 1.0
    pol.moving = np.array([True, False, False])
    assert pol._action(r, np.zeros(2), p).command[0] == 0.0
    pol.reset(start)
    assert not pol.moving.any() and not pol.moved  # every episode starts standing
    # first mode: biased until the episode's first executed move (on any axis), the argmax after it
    pol.flag_bias_mode = "first"
    pol.moving = np.array([False, True, False])  # moving sideways, x standing: onset would bias x
    assert pol._action(r, np.zeros(2), p).command[0] == 1.0  # nothing has moved yet in this episode
    pol.moved = True
    assert pol._action(r, np.zeros(2), p).command[0] == 0.0


def test_the_policy_drives_a_task_episode_from_robot_observations(lora_run):
    """A short episode through the task suite's loop: the finetuned policy sees images and proprioception
    only, and its actions pass the episode's action checks (or it fails with a recorded reason)."""
    from wbvla_cli import tasks
    from wbvla_cli.robots import registry
    from wbvla_cli.tasks import executors, policies
    from wbvla_cli.tasks.episode import run_episode
    from wbvla_cli.tasks.world import TaskWorld

    robot = registry.get("x2")
    task = tasks.get("cart-pushing")
    pol = policies.make(lora_run["run_dir"], task, robot)
    assert pol.needs_image and not getattr(pol, "privileged", False)
    layout = dataclasses.replace(task.layout(np.random.default_rng([0, 0]), "default", 0), max_seconds=1.0)
    world = TaskWorld(robot, layout)
    try:
        r = run_episode(task, world, pol, executors.make("kinematic", robot), variant="default", seed=0,
                        episode=0, image_size=64)  # fmt: skip
    finally:
        world.close()
    assert r.steps >= 5 and "policy" not in r.reason and "range" not in r.reason, r.reason


def test_eval_sim_refuses_a_policy_at_another_image_size(lora_run, tmp_path):
    p = run_cli("eval-sim", "--metric", "tasks", "--task", "cart-pushing", "--policy", lora_run["run_dir"],
                "--episodes", "1", "--runs-root", str(tmp_path / "runs"))  # fmt: skip
    assert_one_line_error(p, "reads 64px head images")
    assert not (tmp_path / "runs").exists()


def test_bad_input_is_one_line_and_leaves_no_run(vla_run, demo_store, loco_store, lams, tmp_path):
    import shutil

    import h5py

    other = tmp_path / "other-layout"  # the same demos with a 7-joint arm: another robot's action layout
    shutil.copytree(demo_store, other)
    for seg in (other / "segments").glob("*.h5"):
        with h5py.File(seg, "r+") as f:
            data = f["arm_targets"][:, :7]
            del f["arm_targets"]
            f["arm_targets"] = data
    small = run_cli_here("collect-ego", "--synthetic", "teleop", "--task", "cart-pushing", "--episodes", "1",
                         "--size", "48", "--workers", "1", "--runs-root", str(tmp_path / "small"), "--json",
                         "--quiet")  # fmt: skip
    assert small.returncode == 0, small.stderr
    root = tmp_path / "runs"
    base = ["finetune", "--runs-root", str(root), "--steps", "2"]
    assert_one_line_error(run_cli(*base, "--vla", lams["loco"], "--data", str(demo_store)), "train-lam")
    assert_one_line_error(
        run_cli_here(*base, "--vla", vla_run, "--data", str(loco_store)), "no task demonstrations"
    )
    assert_one_line_error(run_cli_here(*base, "--data", str(demo_store)), "--vla")
    assert_one_line_error(run_cli_here(*base, "--vla", vla_run, "--data", str(tmp_path / "nope")), "nope")
    assert_one_line_error(run_cli_here(*base, "--vla", vla_run, "--data", str(demo_store), "--lora-target", "qkv"),
                          "--lora-target qkv")  # fmt: skip
    assert_one_line_error(run_cli_here(*base, "--vla", vla_run, "--data", str(other)), "action layout")
    assert_one_line_error(run_cli_here(*base, "--vla", vla_run, "--data", json.loads(small.stdout)["store"]),
                          "reads 64px images")  # fmt: skip
    assert not root.exists()


@pytest.mark.slow
def test_ddp_with_gloo_matches_one_process(vla_run, demo_store, tmp_path):
    from safetensors.numpy import load_file

    common = [
        "finetune",
        "--vla",
        vla_run,
        "--data",
        str(demo_store),
        "--steps",
        "4",
        *FT,
        "--json",
        "--quiet",
    ]
    a, b = one_and_two_processes(common, tmp_path, 29533)
    wa = load_file(str(Path(a["run_dir"]) / "policy.safetensors"))
    wb = load_file(str(Path(b["run_dir"]) / "policy.safetensors"))
    assert set(wa) == set(wb)
    moved = 0
    for k in wa:
        np.testing.assert_allclose(wa[k], wb[k], atol=2e-4, rtol=1e-3, err_msg=k)
    init = load_file(str(Path(vla_run) / "vla.safetensors"))
    moved = sum(not np.allclose(wa[f"vla.{k}"], v) for k, v in init.items() if f"vla.{k}" in wa)
    assert moved > 0  # LoRA, merged, changed the trunk it was trained on


def test_failed_demonstrations_are_left_out(demo_store, tmp_path):
    """An episode the operator failed is a recorded failure, not a demonstration: finetune leaves it out."""
    import shutil

    import h5py

    from wbvla_cli.data.store import ClipStore
    from wbvla_cli.finetune import data

    copy = tmp_path / "store"
    shutil.copytree(demo_store, copy)
    with ClipStore(copy) as st:
        n, seg = len(st.clips), st.clips[0].segment
    with h5py.File(copy / "segments" / f"{seg}.h5", "r+") as f:
        f.attrs["success"] = False
    d = data.load([str(copy)])
    assert d.failed == 1 and len(d.frames) == n - 1


def test_grip_lead_labels_closings_early_and_leaves_openings():
    from wbvla_cli.finetune.data import lead_closings

    g = np.array([[0, 0], [0, 0], [0, 0], [1, 0], [1, 0], [0, 0], [0, 1]], np.float32)
    out = lead_closings(g, 2)
    assert out[:, 0].tolist() == [0, 1, 1, 1, 1, 0, 0]  # the closing at step 3 from step 1; the opening stays
    assert out[:, 1].tolist() == [0, 0, 0, 0, 1, 1, 1]
    assert np.array_equal(lead_closings(g, 0), g)


def test_latent_cross_entropy_is_kept_as_an_option(vla_run, demo_store, tmp_path):
    """--latent-weight: the VLA's LAMs label the demonstrations and the loss keeps predicting them; the LAM
    runs are inputs of the run; held-out top-1 of the codes is reported; --vla none refuses it in one line."""
    from wbvla_cli.finetune.data import load
    from wbvla_cli.finetune.latents import IGNORE, label, load_heads

    out = finetune_run(tmp_path, "--vla", vla_run, "--data", str(demo_store), "--latent-weight", "0.5")
    assert {"latent_top1_mani", "latent_top1_loco"} <= set(out["val"])
    assert all(0.0 <= out["val"][f"latent_top1_{h}"] <= 1.0 for h in ("mani", "loco"))
    run = Path(out["run_dir"])
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines() if x.strip()]
    assert any("loss_latent_ce" in r and r["loss_latent_ce"] > 0 for r in rows)
    roles = {i.get("role") for i in json.loads((run / "manifest.json").read_text())["inputs"]}
    assert roles == {"demos", "vla", "lam-mani", "lam-loco"}
    meta = json.loads((run / "policy.json").read_text())
    assert "vla_meta" not in meta["vla"]  # the sidecar names the pretrained run, not its whole sidecar
    # the labels: each head's codes from (o_t, o_t+k), none where t + k is past the clip's end
    demos = load([str(demo_store)])
    vmeta = json.loads((Path(vla_run) / "vla.json").read_text())
    codes = label(demos, load_heads(vmeta["heads"], demos.image_size))
    assert set(codes) == {"mani", "loco"}
    for per_clip in codes.values():
        c = per_clip[0]
        assert c.shape[0] == len(demos.frames[0]) and (c[:5] != IGNORE).all() and (c[-1] == IGNORE).all()
    p = run_cli("finetune", "--vla", "none", "--data", str(demo_store), "--latent-weight", "1",
                "--runs-root", str(tmp_path / "x"))  # fmt: skip
    assert_one_line_error(p, "--latent-weight needs a pretrained VLA")
    assert not (tmp_path / "x").exists()


def test_augmentation_shifts_and_jitters_each_image_on_its_own_draws():
    from wbvla_cli.finetune.augment import augment

    img = torch.zeros(2, 16, 16, 3, dtype=torch.uint8)
    img[:, 6:10, 6:10] = 200  # a bright square in the middle
    out = augment(img, np.random.default_rng(3), shift=3)
    assert out.shape == img.shape and out.dtype == torch.uint8
    centres = [np.argwhere(o[..., 0].numpy() == 200).mean(0) for o in out]
    moved = [np.abs(c - 7.5).max() for c in centres]
    assert max(moved) > 0 and max(moved) <= 3  # shifted, by at most the pad
    assert not np.allclose(centres[0], centres[1])  # each image its own shift
    again = augment(img, np.random.default_rng(3), shift=3)
    assert torch.equal(out, again)  # the draws are the generator's: a resumed run repeats its batches
    lit = augment(torch.full((4, 8, 8, 3), 100, dtype=torch.uint8), np.random.default_rng(0), color=0.2)
    levels = lit.float().mean(dim=(1, 2, 3))
    assert levels.min() >= 80 and levels.max() <= 120 and levels.std() > 1  # brightness within +-20 %
    assert torch.equal(augment(img, np.random.default_rng(0)), img)  # off by default


def test_augmented_finetune_records_its_options_and_refuses_bad_values(demo_store, tmp_path):
    run = finetune_run(tmp_path, "--vla", "none", "--data", str(demo_store), "--width", "32", "--depth", "1",
                       "--heads", "2", "--shift", "4", "--color", "0.1")  # fmt: skip
    cfg = json.loads((Path(run["run_dir"]) / "config.json").read_text())
    assert cfg["shift"] == 4 and cfg["color"] == 0.1
    root = tmp_path / "bad"
    base = ["finetune", "--runs-root", str(root), "--steps", "2", "--vla", "none", "--data", str(demo_store)]
    assert_one_line_error(run_cli_here(*base, "--shift", "-1"), "--shift")
    assert_one_line_error(run_cli_here(*base, "--color", "1.5"), "--color")
    assert not root.exists()


def test_time_state_puts_the_robots_clock_in_s_t(demo_store, tmp_path):
    """--time-state: s_t gains the seconds since the instruction (normalised by the demonstrations'), the
    sidecar says so, and the policy reads the observation's time; without the state it is refused."""
    from wbvla_cli.contracts import RobotObservation
    from wbvla_cli.finetune.policy import FinetunedPolicy

    run = finetune_run(tmp_path, "--vla", "none", "--data", str(demo_store), "--width", "32", "--depth", "1",
                       "--heads", "2", "--time-state")  # fmt: skip
    meta = json.loads((Path(run["run_dir"]) / "policy.json").read_text())
    assert meta["time_state"] is True and meta["state_layout"]["time"] == "s since the instruction"
    assert meta["normalisation"]["time_std"][0] > 0
    pol = FinetunedPolicy.load(run["run_dir"])
    assert pol.actor.decoder.state.in_features == 16  # 14 arm joints, the pelvis height, the clock
    proprio = start_cart_episode(pol)
    img = np.full((64, 64, 3), 90, np.uint8)
    early, late = (pol.predict(RobotObservation(t, img, proprio, "push the cart")) for t in (0.0, 30.0))
    assert not np.allclose(early[0], late[0])  # the same view and joints, another time: another chunk
    root = tmp_path / "bad"
    p = run_cli_here("finetune", "--runs-root", str(root), "--steps", "2", "--vla", "none", "--data",
                     str(demo_store), "--no-state", "--time-state")  # fmt: skip
    assert_one_line_error(p, "--time-state")
    assert not root.exists()


def test_time_log_resolves_the_first_ticks_and_training_and_the_policy_read_one_clock(demo_store, tmp_path):
    """--time-log S: s_t gains log(1 + t/S) beside the linear clock, which tells t = 0 from t = 0.1 s far
    better; the training batches and the executing policy compute the same two columns for the same time;
    without --time-state, or negative, it is refused in one line."""
    from wbvla_cli.contracts import RobotObservation
    from wbvla_cli.finetune.data import clock, load
    from wbvla_cli.finetune.policy import FinetunedPolicy
    from wbvla_cli.finetune.train import Encoded

    run = finetune_run(tmp_path, "--vla", "none", "--data", str(demo_store), "--width", "32", "--depth", "1",
                       "--heads", "2", "--time-state", "--time-log", "0.1")  # fmt: skip
    meta = json.loads((Path(run["run_dir"]) / "policy.json").read_text())
    norm = meta["normalisation"]
    assert meta["time_log"] == 0.1 and "time_log" in meta["state_layout"] and norm["timelog_std"][0] > 0
    c = clock(np.array([0.0, 0.1]), norm, 0.1)
    assert c.shape == (2, 2)
    assert abs(c[1, 1] - c[0, 1]) > 5 * abs(c[1, 0] - c[0, 0])  # the first tick: far apart on the log clock
    pol = FinetunedPolicy.load(run["run_dir"])
    assert pol.actor.decoder.state.in_features == 17  # 14 arm joints, the pelvis height, two clock columns
    seen: list[torch.Tensor] = []
    pol.actor.decoder.state.register_forward_pre_hook(lambda m, a: seen.append(a[0].detach().clone()))
    proprio = start_cart_episode(pol)
    demos = load([str(demo_store)])
    t = 3 / demos.fps[0]
    pol.predict(RobotObservation(t, np.full((64, 64, 3), 90, np.uint8), proprio, "push the cart"))
    enc = Encoded(demos, norm, pol.tokenizer, 2, time_state=True, time_log=0.1)
    state = enc(np.array([[0, 3]]), "cpu")[2]
    assert torch.allclose(seen[0][0, -2:], state[0, -2:], atol=1e-6)
    assert np.allclose(state[0, -2:].numpy(), clock(np.array([t]), norm, 0.1)[0], atol=1e-6)
    for bad in (["--time-log", "0.1"], ["--time-state", "--time-log", "-1"]):
        root = tmp_path / "bad"
        p = run_cli_here("finetune", "--runs-root", str(root), "--steps", "2", "--vla", "none", "--data",
                         str(demo_store), *bad)  # fmt: skip
        assert_one_line_error(p, "--time-log")
        assert not root.exists()


def test_command_state_sums_the_flags_executed_in_training_and_in_the_loop(demo_store, tmp_path):
    """--command-state: s_t gains the locomotion flags executed since the instruction, summed per axis; a
    training step's columns are its demonstration's flags before it, the executing policy's are the flags it
    executed itself, both normalised alike; without the state, or on demonstrations whose executed flags were
    not the recorded ones (DART on the base), it is refused in one line."""
    from wbvla_cli.contracts import RobotObservation
    from wbvla_cli.finetune.data import command_columns, command_sums, load
    from wbvla_cli.finetune.policy import FinetunedPolicy
    from wbvla_cli.finetune.train import Encoded

    flags = np.array([[2, 1, 1], [2, 1, 1], [1, 1, 0], [1, 2, 0]])  # classes: +x, +x, -psi, +y
    assert command_sums(flags).tolist() == [[0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 0, -1]]
    run = finetune_run(tmp_path, "--vla", "none", "--data", str(demo_store), "--width", "32", "--depth", "1",
                       "--heads", "2", "--command-state")  # fmt: skip
    meta = json.loads((Path(run["run_dir"]) / "policy.json").read_text())
    norm = meta["normalisation"]
    assert meta["command_state"] is True and "command_sums" in meta["state_layout"]
    demos = load([str(demo_store)])
    walked = max(range(len(demos.flags)), key=lambda c: int((demos.flags[c][:, 0] == 2).sum()))
    assert (demos.flags[walked][:, 0] == 2).sum() > 0  # the cart is pushed ahead: forward ticks to sum
    assert norm["command_std"][0] >= 1.0 and len(norm["command_mean"]) == 3
    pol = FinetunedPolicy.load(run["run_dir"])
    assert pol.actor.decoder.state.in_features == 18  # 14 arm joints, the pelvis height, three sums
    t = len(demos.flags[walked]) - 1
    enc = Encoded(demos, norm, pol.tokenizer, 2, command_state=True)
    state = enc(np.array([[walked, t]]), "cpu")[2]
    want = command_columns(command_sums(demos.flags[walked])[t][None], norm)[0]
    assert np.allclose(state[0, -3:].numpy(), want, atol=1e-6) and not np.allclose(want, command_columns(
        np.zeros((1, 3)), norm)[0])  # fmt: skip
    seen: list[torch.Tensor] = []
    pol.actor.decoder.state.register_forward_pre_hook(lambda m, a: seen.append(a[0].detach().clone()))
    proprio = start_cart_episode(pol)
    obs = RobotObservation(0.0, np.full((64, 64, 3), 90, np.uint8), proprio, "push the cart")
    executed = [pol.act_chunk(obs)[0].command[:3] for _ in range(3)]
    for k in range(3):  # tick k read the flags of ticks 0 .. k-1
        before = np.sum(executed[:k], 0) if k else np.zeros(3)
        assert np.allclose(seen[k][0, -3:].numpy(), command_columns(before[None], norm)[0], atol=1e-6)
    assert np.allclose(pol.commanded, np.sum(executed, 0))
    pol.reset(pol.start)
    assert not pol.commanded.any()  # a new episode starts from nothing commanded
    dart = run_cli_here("collect-ego", "--synthetic", "teleop", "--task", "cart-pushing", "--episodes", "2",
                        "--size", "64", "--workers", "1", "--seed", "5", "--loco-noise", "0.5", "--runs-root",
                        str(tmp_path / "dart"), "--json", "--quiet")  # fmt: skip
    assert dart.returncode == 0 and json.loads(dart.stdout)["episodes"]["success"] >= 1, (
        dart.stderr
    )  # one kept
    for bad in (
        ["--data", str(demo_store), "--no-state"],
        ["--data", str(demo_store), json.loads(dart.stdout)["store"]],
    ):
        root = tmp_path / "bad"
        p = run_cli_here("finetune", "--runs-root", str(root), "--steps", "2", "--vla", "none", *bad,
                         "--command-state")  # fmt: skip
        assert_one_line_error(p, "--command-state")
        assert not root.exists()


def test_the_conv_stem_gives_the_patch_grid_and_one_images_tokens_do_not_depend_on_the_batch():
    """--stem conv: log2(patch) stride-2 convolutions reach the patch embedding's token grid; GroupNorm, not
    BatchNorm, so a 10 Hz tick of one image gets exactly its row of a training batch; bad stems are refused."""
    from wbvla_cli.errors import ConfigError
    from wbvla_cli.vla.config import check_stem
    from wbvla_cli.vla.model import image_stem

    torch.manual_seed(0)
    x = torch.randn(3, 3, 64, 64)
    for patch in (2, 8, 16):
        conv, flat = image_stem("conv", patch, 32), image_stem("patch", patch, 32)
        assert conv(x).shape == flat(x).shape == (3, 32, 64 // patch, 64 // patch)
        assert (
            sum(isinstance(m, torch.nn.Conv2d) and m.stride == (2, 2) for m in conv.modules())
            == patch.bit_length() - 1
        )
        torch.testing.assert_close(conv(x[1:2]), conv(x)[1:2])
    for kind, patch, fragment in (
        ("conv", 12, "power of two"),
        ("conv", 1, "power of two"),
        ("cnn", 16, "--stem"),
    ):
        with pytest.raises(ConfigError, match=fragment):
            check_stem(kind, patch)


def test_a_conv_stem_policy_records_its_stem_and_reloads(demo_store, vla_run, tmp_path):
    from wbvla_cli.finetune.train import load_policy

    run = finetune_run(tmp_path, "--vla", "none", "--data", str(demo_store), "--width", "32", "--depth", "1",
                       "--heads", "2", "--stem", "conv")  # fmt: skip
    meta = json.loads((Path(run["run_dir"]) / "policy.json").read_text())
    assert meta["arch"]["stem"] == "conv" and meta["arch"]["patch"] == 16
    actor, _, _ = load_policy(run["run_dir"])
    assert isinstance(
        actor.vla.patch, torch.nn.Sequential
    )  # the stem rebuilt from the sidecar, not a patchify
    root = tmp_path / "bad"
    base = ["finetune", "--runs-root", str(root), "--steps", "2", "--data", str(demo_store)]
    assert_one_line_error(run_cli_here(*base, "--vla", "none", "--stem", "conv", "--patch", "12"), "--patch")
    assert_one_line_error(run_cli_here(*base, "--vla", "none", "--stem", "vit"), "--stem")
    assert_one_line_error(run_cli_here(*base, "--vla", vla_run, "--stem", "conv"), "pretrain-vla --stem")
    assert not root.exists()


@pytest.mark.slow
def test_dagger_records_the_operator_while_the_learner_drives(demo_store, lora_run, tmp_path):
    """collect-ego --dagger: every step labelled by the operator, executed by the learner in its blocks; with
    the operator's share at 1 the store is the plain demonstrations', at 0 the learner drives throughout; the
    DAgger episodes are kept by finetune whatever their outcome."""
    from wbvla_cli.data.store import ClipStore

    learner = lora_run["run_dir"]
    args = ["collect-ego", "--synthetic", "teleop", "--task", "cart-pushing", "--episodes", "1", "--size", "64",
            "--workers", "1", "--seed", "5", "--dagger", learner, "--json", "--quiet"]  # fmt: skip
    all_op = json.loads(run_cli(*args, "--dagger-beta", "1", "--runs-root", str(tmp_path / "b1")).stdout)
    all_le = json.loads(run_cli(*args, "--dagger-beta", "0", "--runs-root", str(tmp_path / "b0")).stdout)
    with ClipStore(demo_store) as plain, ClipStore(all_op["store"]) as op, ClipStore(all_le["store"]) as le:
        i = [int(plain.segment_attrs(k)["episode"]) for k in range(len(plain.clips))].index(0)
        for key in ("loco_command", "arm_targets", "gripper"):  # the operator drove: the plain demonstration
            assert np.array_equal(op.per_frame(0, key), plain.per_frame(i, key)), key
        assert not op.per_frame(0, "driver").any() and le.per_frame(0, "driver").all()
        a = le.segment_attrs(0)
        assert a["dagger"] == learner and float(a["dagger_beta"]) == 0 and float(a["learner_share"]) == 1
        # the joints follow what was executed (the learner's targets), the labels are the operator's: they lie
        # further from the next measured joints than when the operator's own targets were executed
        gap = {
            n: float(np.abs(s.per_frame(0, "arm_joints")[1:] - s.per_frame(0, "arm_targets")[:-1]).mean())
            for n, s in (("op", op), ("le", le))
        }
        assert gap["le"] > 2 * gap["op"], gap
        plain_ok = sum(bool(plain.segment_attrs(k)["success"]) for k in range(len(plain.clips)))
    ft = finetune_run(tmp_path / "ft", "--vla", "none", "--data", str(demo_store), all_le["store"])
    man = json.loads((Path(ft["run_dir"]) / "manifest.json").read_text())
    assert '"dagger_episodes": 1' in json.dumps(man) and f'"demos": {plain_ok + 1}' in json.dumps(man)
    bad = ["collect-ego", "--synthetic", "teleop", "--task", "cart-pushing", "--episodes", "1", "--workers", "1",
           "--runs-root", str(tmp_path / "x")]  # fmt: skip
    p = run_cli_here(*bad, "--size", "64", "--dagger", str(Path(demo_store).parent))
    assert_one_line_error(p, "--dagger", "collect-ego")  # a run of another stage
    p = run_cli_here(*bad, "--size", "64", "--dagger", str(tmp_path / "no-such-run"))
    assert_one_line_error(p, "--dagger", "not a directory")
    p = run_cli_here(*bad, "--size", "64", "--dagger", learner, "--dagger-beta", "1.5")
    assert_one_line_error(p, "--dagger-beta")
    assert_one_line_error(run_cli_here(*bad, "--size", "32", "--dagger", learner), "--dagger", "64px")
    assert_one_line_error(run_cli_here(*bad, "--dagger-beta", "0.3"), "--dagger-beta", "with --dagger")
    assert_one_line_error(run_cli_here("collect-ego", "--synthetic", "loco", "--dagger", learner, "--runs-root",
                                       str(tmp_path / "x")), "--dagger")  # fmt: skip
    assert not (tmp_path / "x").exists() or not any((tmp_path / "x").rglob("manifest.json"))


def test_height_levels_group_the_demonstrated_heights():
    from wbvla_cli.errors import ConfigError
    from wbvla_cli.finetune.data import Demos, height_class, height_levels

    h = np.array([0.741, 0.742, 0.62, 0.6205, 0.5, 0.741])
    reg = np.zeros((len(h), 15), np.float32)
    reg[:, 14] = h
    d = Demos([], [], [reg], [], [], [], [], ["train"], robot="x2", image_size=64)
    levels = height_levels(d)
    np.testing.assert_allclose(levels, [0.5, 0.62025, 0.7413333], atol=1e-6)
    assert height_class(np.array([[0.61, 0.74], [0.51, 0.66]]), levels).tolist() == [[1, 2], [0, 1]]
    d.reg[0][:, 14] = np.linspace(0.6, 0.74, len(h))  # 28 mm apart: every value its own level
    assert len(height_levels(d)) == len(h)
    with pytest.raises(ConfigError, match="levels"):
        height_levels(d, most=3)
    d.reg[0] = np.zeros((50, 15), np.float32)
    d.reg[0][:, 14] = np.linspace(0.6, 0.74, 50)  # 3 mm steps: a continuous squat, no level held
    with pytest.raises(ConfigError, match="continuously"):
        height_levels(d)


def _with_heights(src: Path, dst: Path, fill) -> Path:
    """A copy of a demonstration store whose commanded h* (loco_command[:, 3]) per segment is ``fill(n)``."""
    import shutil

    import h5py

    shutil.copytree(src, dst)
    for seg in (dst / "segments").glob("*.h5"):
        with h5py.File(seg, "r+") as f:
            cmd = f["loco_command"][:]
            cmd[:, 3] = fill(len(cmd))
            f["loco_command"][:] = cmd
    return dst


def test_height_classes_execute_one_of_the_demonstrated_levels(demo_store, tmp_path):
    """--height-classes: the sidecar keeps the demonstrations' levels, the decoder classifies over them, the
    held-out error is that of the chosen level, and every executed h* is one of them; a store whose h* moves
    continuously is refused in one line without a run directory."""
    from wbvla_cli.contracts import EpisodeStart, Proprioception, RobotObservation
    from wbvla_cli.finetune.policy import FinetunedPolicy

    squat = _with_heights(
        demo_store, tmp_path / "squat", lambda n: np.where(np.arange(n) < n // 2, 0.741, 0.62)
    )
    out = finetune_run(tmp_path / "runs", "--vla", "none", "--data", str(squat), "--width", "32", "--depth", "1",
                       "--heads", "2", "--height-classes", "--no-height-state")  # fmt: skip
    meta = json.loads((Path(out["run_dir"]) / "policy.json").read_text())
    np.testing.assert_allclose(meta["height_levels"], [0.62, 0.741], atol=1e-6)
    acc = out["val"]["height_accuracy"]
    assert (
        0.0 <= acc <= 1.0
    )  # each wrong level is 0.121 m off, a right one 0: the error is the chosen level's
    assert out["val"]["height_l1_m"] == pytest.approx((1 - acc) * 0.121, abs=1e-5)
    pol = FinetunedPolicy.load(out["run_dir"])
    assert pol.actor.decoder.height.out_features == 2
    pol.reset(EpisodeStart("push the cart", pol.robot.name, tuple(pol.meta["action_layout"]["arm"]),
                           np.zeros(14), -np.full(14, 3.0), np.full(14, 3.0), 0.741, 64))  # fmt: skip
    n = len(pol.robot.actuated_joints)
    rng = np.random.default_rng(0)
    for t in range(6):
        img = rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)
        act = pol.act(RobotObservation(t / 10, img, Proprioception(np.zeros(n), np.zeros(n),
                                                                   np.array([1.0, 0, 0, 0]), 0.741), "push the cart"))  # fmt: skip
        assert min(abs(act.command[3] - x) for x in meta["height_levels"]) < 1e-9
    ramp = _with_heights(demo_store, tmp_path / "ramp", lambda n: np.linspace(0.6, 0.741, n))
    root = tmp_path / "bad"
    p = run_cli_here("finetune", "--runs-root", str(root), "--steps", "2", "--vla", "none", "--data", str(ramp),
                     "--height-classes")  # fmt: skip
    assert_one_line_error(p, "--height-classes")
    assert not root.exists()


def test_flag_balance_weights_the_rare_flag_classes(demo_store, tmp_path):
    """--flag-balance p: each flag class weighs frequency^-p over the training clips (0 for a class never
    seen), the mean weight over the labels stays 1, and p = 1 gives every seen class the same total weight;
    the weighted cross-entropy with all weights 1 is the plain one; a training run records p; p > 1 refused."""
    import torch.nn.functional as F

    from wbvla_cli.finetune import model as M
    from wbvla_cli.finetune.data import Demos, flag_class_weights

    flags = np.ones((20, 3), np.int64)  # s_x: 15 zero, 4 forward, 1 back; s_y: all zero; s_psi: 10 left
    flags[15:19, 0], flags[19, 0], flags[:10, 2] = 2, 0, 0
    d = Demos(
        [], [], [], [], [flags, np.full((5, 3), 2)], [], [], ["train", "val"], robot="x2", image_size=64
    )
    np.testing.assert_array_equal(flag_class_weights(d, 0.0), [[1, 1, 1], [0, 1, 0], [1, 1, 0]])
    w = flag_class_weights(d, 1.0)  # the held-out clip's labels are not counted
    for a in range(3):
        counts = np.bincount(flags[:, a], minlength=3)
        assert np.isclose((counts * w[a]).sum() / len(flags), 1.0)
        assert np.allclose((counts * w[a])[counts > 0], (counts * w[a])[counts > 0][0])
    half = flag_class_weights(d, 0.5)[0]
    assert half[0] > half[2] > half[1] > 0  # the rarer, the heavier
    logits = torch.randn(4, 10, 3, 3)
    target = torch.randint(0, 3, (4, 10, 3))
    zeros = torch.zeros(4, 10, 15)
    out = (zeros, torch.zeros(4, 10, 2), logits, zeros[..., :0])
    plain = F.cross_entropy(logits.flatten(0, 2), target.flatten())
    _, parts = M.loss(out, zeros, torch.zeros(4, 10, 2), target, zeros[..., 0].long(), 1.0, 1.0, 1.0,
                      torch.ones(3, 3))  # fmt: skip
    assert torch.isclose(parts["flag_ce"], plain)
    only_forward = torch.tensor([[0.0, 0.0, 1.0], [0, 0, 0], [0, 0, 0]])  # s_x = +1 labels alone count
    _, parts = M.loss(out, zeros, torch.zeros(4, 10, 2), target, zeros[..., 0].long(), 1.0, 1.0, 1.0,
                      only_forward)  # fmt: skip
    pick = target[..., 0] == 2
    assert torch.isclose(parts["flag_ce"], F.cross_entropy(logits[..., 0, :][pick], target[..., 0][pick]))
    run = option_run_and_refusal(demo_store, tmp_path, "--flag-balance", "0.5", "1.5")
    assert np.isfinite(run["val"]["flag_accuracy"])


def test_scene_weight_trains_an_auxiliary_head_the_policy_never_reads(demo_store, tmp_path):
    """The demonstrations record the scene pose (the task's object in the pelvis heading frame, the pelvis
    yaw); --scene-weight regresses it from the VLA's states through its own query, reports its held-out error,
    and the policy acts from the same inputs as without it; a store without the array and a negative weight
    are refused in one line without a run directory."""
    import shutil

    import h5py

    from wbvla_cli.contracts import EpisodeStart, Proprioception, RobotObservation
    from wbvla_cli.data.store import ClipStore
    from wbvla_cli.finetune.policy import FinetunedPolicy

    with ClipStore(demo_store) as st:
        pose = np.asarray(st.per_frame(0, "scene_pose"))
    assert pose.shape[1] == 3 and np.isfinite(pose).all()
    assert pose[0, 0] > 0.2 and abs(pose[0, 2]) < 0.1  # the cart's handle ahead, the robot facing it
    assert pose[-1, 0] != pytest.approx(pose[0, 0], abs=1e-3)  # the object's place in the pelvis frame moves
    run = finetune_run(tmp_path, "--vla", "none", "--data", str(demo_store), "--width", "32", "--depth", "1",
                       "--heads", "2", "--scene-weight", "1")  # fmt: skip
    assert run["val"]["scene_xy_l1_m"] > 0 and run["val"]["scene_yaw_l1_rad"] >= 0
    meta = json.loads((Path(run["run_dir"]) / "policy.json").read_text())
    assert meta["scene_dim"] == 3 and meta["normalisation"]["scene_std"][0] > 0
    pol = FinetunedPolicy.load(run["run_dir"])
    x = (torch.zeros(2, 64, 64, 3, dtype=torch.uint8), torch.from_numpy(pol.tokenizer(["push the cart"] * 2)),
         torch.zeros(2, 15))  # fmt: skip
    with torch.no_grad():
        plain = pol.actor(*x)
        out, extras = pol.actor(*x, scene=True)
    assert extras["scene"].shape == (2, 3)
    assert all(torch.equal(a, b) for a, b in zip(plain, out, strict=True))  # the head changes no action
    pol.reset(EpisodeStart("push the cart", pol.robot.name, tuple(meta["action_layout"]["arm"]), np.zeros(14),
                           -np.full(14, 3.0), np.full(14, 3.0), 0.7, 64))  # fmt: skip
    n = len(pol.robot.actuated_joints)
    proprio = Proprioception(np.zeros(n), np.zeros(n), np.array([1.0, 0, 0, 0]), 0.7)
    assert np.isfinite(pol.predict(RobotObservation(0.0, np.full((64, 64, 3), 90, np.uint8), proprio,
                                                    "push the cart"))[0]).all()  # fmt: skip
    old = tmp_path / "no-scene"  # demonstrations recorded before the array existed
    shutil.copytree(demo_store, old)
    for seg in (old / "segments").glob("*.h5"):
        with h5py.File(seg, "r+") as f:
            del f["scene_pose"]
    root = tmp_path / "bad"
    base = ["finetune", "--runs-root", str(root), "--steps", "2", "--vla", "none"]
    assert_one_line_error(run_cli_here(*base, "--data", str(old), "--scene-weight", "1"), "scene_pose")
    assert_one_line_error(
        run_cli_here(*base, "--data", str(demo_store), "--scene-weight", "-1"), "--scene-weight"
    )
    assert_one_line_error(run_cli_here(*base, "--data", str(demo_store), "--scene-input"), "--scene-weight")
    assert not root.exists()


def test_scene_input_feeds_the_heads_estimate_to_the_actions(demo_store, tmp_path):
    """--scene-input: the decoder adds its scene head's estimate to the chunk queries, so the actions move
    with the estimate (and the estimate's gradient comes from the auxiliary loss alone: detached)."""
    from wbvla_cli.finetune.train import load_policy

    run = finetune_run(tmp_path, "--vla", "none", "--data", str(demo_store), "--width", "32", "--depth", "1",
                       "--heads", "2", "--scene-weight", "1", "--scene-input")  # fmt: skip
    meta = json.loads((Path(run["run_dir"]) / "policy.json").read_text())
    assert meta["scene_input"] is True and meta["scene_dim"] == 3
    actor, tok, _ = load_policy(run["run_dir"])
    x = (torch.from_numpy(np.random.default_rng(0).integers(0, 255, (2, 64, 64, 3), dtype=np.uint8)),
         torch.from_numpy(tok(["push the cart"] * 2)), torch.zeros(2, 15))  # fmt: skip
    with torch.no_grad():
        before = actor(*x)[0]
        actor.decoder.scene_head[-1].bias += 1.0  # another estimate, everything else the same
        after = actor(*x)[0]
    assert not torch.allclose(before, after)
    states = actor.vla.action_states(*x[:2])
    reg, *_ = actor.decoder(states, x[2])
    reg.sum().backward()
    assert actor.decoder.scene_head[-1].weight.grad is None  # the actions do not train the estimate
    assert actor.decoder.scene_in.weight.grad is not None


def test_keyframes_are_where_the_demonstration_departs_from_what_the_robot_does(demo_store, tmp_path):
    """A keyframe: a gripper command or a flag other than the step before's (before the first step: open
    hands, no flag), or an h* more than 1 cm from the measured pelvis height; --keyframe-weight K weighs them
    1 + K in every loss term, a weight of 1 everywhere is the plain loss; a negative K is refused."""
    import torch.nn.functional as F

    from wbvla_cli.finetune import model as M
    from wbvla_cli.finetune.data import Demos

    T = 6
    flags = np.ones((T, 3), np.int64)
    flags[0, 0] = 2  # a step forward on the first tick: a keyframe
    flags[1, 0] = 2  # held: not one
    grip = np.zeros((T, 2), np.float32)
    grip[3:, 1] = 1.0  # the right hand closes at step 3
    state = np.zeros((T, 17), np.float32)
    state[:, -1] = 0.74
    reg = np.zeros((T, 15), np.float32)
    reg[:, -1] = 0.74
    reg[5, -1] = 0.61  # a squat commanded at step 5, the pelvis still up
    state[4, -1] = 0.735  # within 1 cm of h*: no squat under way
    d = Demos([np.zeros((T, 8, 8, 3), np.uint8)], [state], [reg], [grip], [flags], ["x"], ["t"], ["train"],
              robot="x2", image_size=8)  # fmt: skip
    assert d.keyframes(0).tolist() == [True, False, True, True, False, True]  # step 2: the flag drops
    logits, target = torch.randn(3, 4, 3, 3), torch.randint(0, 3, (3, 4, 3))
    reg_p, reg_t = torch.randn(3, 4, 15), torch.randn(3, 4, 15)
    grip_p, grip_t = torch.randn(3, 4, 2), torch.randint(0, 2, (3, 4, 2)).float()
    out = (reg_p, grip_p, logits, reg_p[..., :0])
    h = torch.zeros(3, 4, dtype=torch.long)
    plain, _ = M.loss(out, reg_t, grip_t, target, h, 1.0, 1.0)
    ones, _ = M.loss(out, reg_t, grip_t, target, h, 1.0, 1.0, sample_w=torch.ones(3))
    assert torch.isclose(plain, ones)
    _, parts = M.loss(out, reg_t, grip_t, target, h, 1.0, 1.0, sample_w=torch.tensor([0.0, 1.0, 0.0]))
    assert torch.isclose(parts["l1"], F.l1_loss(reg_p[1], reg_t[1]))  # the weighted sample alone counts
    assert torch.isclose(parts["flag_ce"], F.cross_entropy(logits[1].flatten(0, 1), target[1].flatten()))
    run = option_run_and_refusal(demo_store, tmp_path, "--keyframe-weight", "4", "-1")
    assert np.isfinite(run["val"]["arm_l1_rad"])
