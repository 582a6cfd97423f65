"""A task policy across the wire (``--policy zmq:tcp://HOST:PORT`` in eval-sim, and ``serve --sim``): each
tick's observation goes to the policy server and its action comes back, so an evaluation through the wire runs
the same episodes as one in process (same seeds, same actions; only the latency differs).
Imports numpy, pyzmq and msgpack only."""

from __future__ import annotations

import numpy as np

from wbvla_cli.contracts import EpisodeStart, RobotObservation, WholeBodyAction
from wbvla_cli.serve.client import PolicyClient, secret_from_env

PREFIX = "zmq:"


class RemotePolicy:
    needs_image = True
    privileged = False

    def __init__(self, connect: str, timeout_ms: int = 5000):
        self.client = PolicyClient(connect, secret_from_env(), timeout_ms=timeout_ms)
        self.meta = self.client.hello()
        self.image_size = int(self.meta["image_size"])
        self.timing: list[dict[str, float]] = []

    def reset(self, start: EpisodeStart) -> None:
        self.client.request({"kind": "reset", "start": {
            "instruction": start.instruction, "robot": start.robot,
            "arm_default": np.asarray(start.arm_default, np.float64), "arm_lower": np.asarray(start.arm_lower, np.float64),
            "arm_upper": np.asarray(start.arm_upper, np.float64), "stance_height": float(start.stance_height)}})  # fmt: skip

    def act(self, obs: RobotObservation) -> WholeBodyAction:
        p = obs.proprio
        reply = self.client.request({"kind": "act", "obs": {
            "image": obs.head_rgb, "joint_pos": np.asarray(p.joint_pos, np.float64),
            "joint_vel": np.asarray(p.joint_vel, np.float64), "base_quat": np.asarray(p.base_quat, np.float64),
            "stance_height": float(p.stance_height), "time": float(obs.time), "instruction": obs.instruction}})  # fmt: skip
        self.timing.append(reply.get("timing", {}))
        a = reply["action"]
        return WholeBodyAction.from_wire(a)
