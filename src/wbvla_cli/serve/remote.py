"""A task policy across the wire (``--policy zmq:tcp://HOST:PORT`` in eval-sim, and ``serve --sim``): each
tick's observation goes to the policy server and its action comes back, so an evaluation through the wire runs
the same episodes as one in process (same seeds, same actions; only the latency differs).
Imports numpy, pyzmq and msgpack only."""

from __future__ import annotations

from wbvla_cli.contracts import EpisodeStart, RobotObservation, WholeBodyAction
from wbvla_cli.serve import wire
from wbvla_cli.serve.client import connect_from_env

PREFIX = "zmq:"


class RemotePolicy:
    needs_image = True
    privileged = False

    def __init__(self, connect: str, timeout_ms: int = 5000):
        self.client = connect_from_env(connect, timeout_ms)
        self.meta = self.client.hello()
        self.image_size = int(self.meta["image_size"])
        self.timing: list[dict[str, float]] = []

    def reset(self, start: EpisodeStart) -> None:
        self.client.request(wire.start_message(start))

    def act(self, obs: RobotObservation) -> WholeBodyAction:
        reply = self.client.act(obs)
        self.timing.append(reply.get("timing", {}))
        return WholeBodyAction.from_wire(reply["action"])
