"""A finetune run as a task policy (:class:`~wbvla_cli.contracts.TaskPolicy`): head RGB, instruction and
proprioception in, a whole-body action out, once per 10 Hz tick.

Each tick the model predicts an action chunk a_t .. a_{t+H-1}; the action executed at tick t is the
temporal ensemble of every prediction made for t so far (ACT): weights exp(-m * i) with i = 0 the oldest
prediction, regression outputs averaged, gripper and flag probabilities averaged then the most likely class
taken (a gripper closes at an ensembled probability of at least 0.5; with ``--height-classes`` h* is the
most likely stance level). Arm targets are clipped to the joint limits, h* to the stance-height range.
``flag_bias`` (0 as loaded) moves the flags' decision toward moving: the run-time prior of ``eval-sim
--flag-prior B[:onset|:first]`` and ``serve --flag-prior`` (:func:`parse_flag_prior`, docs/vla.md).
With ``command_state`` the policy sums the flags it executes, per axis, from its episode's reset: s_t's
last columns, as the demonstrations' flags before each step were in training.
"""

from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np
import torch

from wbvla_cli.contracts import (
    ARM_DOF,
    MAX_SQUAT_DROP,
    EpisodeStart,
    RobotObservation,
    WholeBodyAction,
)
from wbvla_cli.errors import ConfigError
from wbvla_cli.finetune.data import clock, command_columns, state_columns

Prediction = tuple[
    np.ndarray, ...
]  # regression, gripper probabilities, flag probabilities[, h* level probabilities]

_MOVING = np.array([1.0, 0.0, 1.0])  # the flag classes -1, 0, 1: the two that move
FLAG_PRIOR_MODES = {"": "always", "onset": "onset", "first": "first"}


def parse_flag_prior(text: str) -> tuple[float, str]:
    """``B[:onset|:first]`` -> (B, mode): each axis's flag becomes the argmax of log p(class) + B over the two
    moving classes and log p(stand), so a move is taken once its ensembled probability exceeds exp(-B) times
    standing's (logit adjustment, Menon et al., ICLR 2021); on every tick, with ``:onset`` only on an axis
    whose last executed flag stood, with ``:first`` only until the episode's first executed move. B = 0 is
    the plain argmax, to the bit."""
    b, _, mode = str(text).strip().partition(":")
    try:
        bias = float(b)
    except ValueError:
        raise ConfigError(
            f"--flag-prior {text!r}: B must be a number (B[:onset|:first], e.g. 3.0:first)"
        ) from None
    if not np.isfinite(bias) or not 0.0 <= bias <= 20.0:
        raise ConfigError(f"--flag-prior {text!r}: B must be in [0, 20] (log-odds toward moving)")
    if mode not in FLAG_PRIOR_MODES:
        raise ConfigError(f"--flag-prior {text!r}: the modes are ':onset' and ':first' (got {mode!r})")
    return bias, FLAG_PRIOR_MODES[mode]


class FinetunedPolicy:
    needs_image = True
    privileged = False

    def __init__(self, actor, tokenizer, meta: dict, device: str = "cpu"):
        from wbvla_cli.robots import registry

        self.actor, self.tokenizer, self.meta, self.device = actor, tokenizer, meta, device
        self.robot = registry.get(self.meta["robot"])
        order = list(self.robot.actuated_joints)
        self.arm_idx = np.array([order.index(j) for j in self.meta["action_layout"]["arm"]])
        self.grip_idx = np.array([order.index(j) for j in self.robot.grippers])
        self.cols = state_columns(
            bool(self.meta.get("gripper_state", False)), bool(self.meta.get("height_state", True))
        )
        self.time_state = bool(self.meta.get("time_state", False))
        self.time_log = float(self.meta.get("time_log", 0.0))
        self.command_state = bool(self.meta.get("command_state", False))
        self.norm = norm = self.meta["normalisation"]
        self.s_mean, self.s_std, self.r_mean, self.r_std = (
            np.asarray(norm[k], np.float32) for k in ("state_mean", "state_std", "reg_mean", "reg_std")
        )
        self.chunk, self.m = int(self.meta["chunk"]), float(self.meta["ensemble"])
        self.m_flags = self.m  # the flags' own decay: m unless a probe sets it (examples/ensemble_probe.py)
        self.flag_bias = 0.0  # log-odds added to a move on each axis (set_flag_prior): 0, the argmax
        self.flag_bias_mode = "always"  # "onset": only on an axis that stands; "first": until the first move
        self.image_size = int(self.meta["image_size"])
        self.levels = np.asarray(self.meta.get("height_levels") or [], np.float64)  # h* classified over these

    @classmethod
    def load(cls, run_dir: str | Path, device: str = "cpu") -> FinetunedPolicy:
        """The policy of a complete finetune run, from its files."""
        from wbvla_cli.finetune.train import load_policy

        return cls(*load_policy(run_dir, device), device=device)

    def set_flag_prior(self, text: str | None) -> None:
        """Decode the flags with the run-time prior ``B[:onset|:first]`` (:func:`parse_flag_prior`); None or
        "" keeps the plain argmax. The weights are not touched."""
        self.flag_bias, self.flag_bias_mode = parse_flag_prior(text) if text else (0.0, "always")

    @property
    def decoding(self) -> dict:
        """How the flags are decoded: what a run record or a handshake states beside the policy."""
        return {"flag_prior": self.flag_bias, "flag_prior_mode": self.flag_bias_mode, "ensemble": self.m}

    def reset(self, start: EpisodeStart) -> None:
        if start.robot != self.meta["robot"]:
            raise ConfigError(f"a policy of robot '{self.meta['robot']}' cannot drive robot '{start.robot}'")
        if start.image_size != self.image_size:
            raise ConfigError(
                f"the policy reads {self.image_size}px head images, the episode gives {start.image_size}px"
            )
        self.start = start
        self.text = torch.from_numpy(self.tokenizer([start.instruction])).to(self.device)
        self.pending: deque[list[Prediction]] = deque()  # per future tick: the predictions made for it
        self.moving = np.zeros(3, dtype=bool)  # per axis: the last executed flag moved
        self.moved = False  # any executed flag has moved in this episode
        self.commanded = np.zeros(3)  # the flags executed so far, summed per axis (--command-state)
        self.lo, self.hi = np.asarray(start.arm_lower), np.asarray(start.arm_upper)
        self.h_lo, self.h_hi = start.stance_height - MAX_SQUAT_DROP, start.stance_height

    @torch.no_grad()
    def predict(self, obs: RobotObservation) -> Prediction:
        """The chunk for this tick: regression (H, REG) in physical units, gripper closed probabilities
        (H, GRIPPERS), flag probabilities (H, 3, 3) and, with h* classified, its level probabilities
        (H, levels)."""
        if obs.head_rgb is None:
            raise ConfigError("the finetuned policy needs the head camera image")
        q = obs.proprio.joint_pos
        state = np.concatenate([q[self.arm_idx], q[self.grip_idx], [obs.proprio.stance_height]]).astype(
            np.float32
        )
        s_t = ((state - self.s_mean) / self.s_std)[self.cols]
        if self.time_state:  # the robot's clock: seconds since the instruction, as in training
            s_t = np.append(s_t, clock(np.array([obs.time]), self.norm, self.time_log)[0])
        if self.command_state:  # what this policy has commanded since the instruction, as in training
            s_t = np.append(s_t, command_columns(self.commanded[None], self.norm)[0])
        s = torch.from_numpy(s_t.astype(np.float32))[None].to(self.device)
        frame = np.array(obs.head_rgb, dtype=np.uint8)  # a writable copy (wire arrays are read-only)
        img = torch.from_numpy(frame)[None].to(self.device)
        reg, grip, flags, levels = self.actor(img, self.text, s if self.meta["use_state"] else None)
        out = (reg[0].cpu().numpy() * self.r_std + self.r_mean, grip[0].sigmoid().cpu().numpy(),
               flags[0].softmax(-1).cpu().numpy())  # fmt: skip
        return (*out, levels[0].softmax(-1).cpu().numpy()) if len(self.levels) else out

    def act(self, obs: RobotObservation) -> WholeBodyAction:
        return self.act_chunk(obs)[0]

    def executed_instead(self, planned: WholeBodyAction, executed: WholeBodyAction) -> None:
        """Another action than this tick's ``planned`` one was executed (DAgger's operator blocks): its flags
        count in the sums of what was executed (--command-state) in place of this policy's."""
        self.commanded += np.asarray(executed.command[:3]) - np.asarray(planned.command[:3])

    def _bias(self) -> np.ndarray:
        """(3, 3) log-odds added to the flag classes: ``flag_bias`` on the moving ones; with mode "onset" only on
        the axes whose last executed flag stood, with "first" only until the episode's first executed move."""
        b = np.full(3, self.flag_bias)
        if self.flag_bias_mode == "onset":
            b[self.moving] = 0.0
        elif self.flag_bias_mode == "first" and self.moved:
            b[:] = 0.0
        return b[:, None] * _MOVING

    def _action(self, r: np.ndarray, pg: np.ndarray, pr: np.ndarray, ph: np.ndarray | None = None
                ) -> WholeBodyAction:  # fmt: skip
        arm = np.clip(r[:ARM_DOF], self.lo, self.hi)
        grip = (pg >= 0.5).astype(np.float64)
        score = (np.log(np.maximum(pr, 1e-12)) + self._bias()) if self.flag_bias else pr  # 0: plain argmax
        flags = np.argmax(score, -1).astype(np.float64) - 1.0  # classes 0, 1, 2 -> -1, 0, 1
        h = float(self.levels[int(np.argmax(ph))] if ph is not None else r[ARM_DOF])
        h = float(np.clip(h, self.h_lo, self.h_hi))
        return WholeBodyAction(arm, grip, np.concatenate([flags, [h]]))

    def act_chunk(self, obs: RobotObservation) -> tuple[WholeBodyAction, list[WholeBodyAction]]:
        """The ensembled action for this tick, and the raw chunk (this tick's prediction for t, t+1, ...)."""
        out = self.predict(obs)
        while len(self.pending) < self.chunk:
            self.pending.append([])
        for i in range(self.chunk):  # prediction i of this chunk is for tick t + i
            self.pending[i].append(tuple(o[i] for o in out))  # type: ignore[arg-type]
        preds = self.pending.popleft()  # every prediction for this tick, oldest first
        w, w_flags = (np.exp(-m * np.arange(len(preds))) for m in (self.m, self.m_flags))
        w, w_flags = w / w.sum(), w_flags / w_flags.sum()  # k = 2, the flag probabilities: their own decay
        avg = [np.asarray(sum(wi * p[k] for wi, p in zip(w_flags if k == 2 else w, preds, strict=True)))
               for k in range(len(out))]  # fmt: skip
        act = self._action(*avg)
        chunk = [self._action(*(o[i] for o in out)) for i in range(self.chunk)]
        self.moving = act.command[:3] != 0.0
        self.commanded += act.command[:3]
        self.moved = self.moved or bool(self.moving.any())
        return act, chunk
