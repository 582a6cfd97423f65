"""The VLA side: a ZeroMQ ROUTER that answers the robot's requests with a finetuned policy.

Requests (msgpack maps, :mod:`wire`), each with an ``id`` echoed in its reply:

- ``hello``: the policy's metadata (image size, action layout, rates, chunk, versions), before any action;
- ``health``: requests served, errors by reason, uptime, the last inference time;
- ``reset``: a new episode (``start``: instruction, robot, arm joints, default pose and limits, stance height);
- ``act``: ``obs`` (head RGB, joint positions and velocities, base quaternion, stance height, time,
  instruction) -> ``action`` for the tick (one float64 vector: arm | gripper | command, the layout named by
  the handshake's ``action_vector``), its ``chunk`` ((chunk, 20) float32, one action per 10 Hz tick ahead),
  ``t_obs`` and ``timing`` (queue and inference ms).

Every message is validated before the model sees it; a bad one gets ``{"ok": false, "error": ...}`` naming the
problem and the server keeps serving. Unauthenticated messages (a secret set, mac missing or wrong) are dropped
without a reply; with CURVE (:mod:`curve`) a peer whose public key is not authorized never completes the
handshake. Oversized messages are cut at the transport (ZMQ_MAXMSGSIZE). Every refusal is counted by
reason (``health``).
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import zmq

from wbvla_cli.contracts import ARM_DOF, EpisodeStart, Proprioception, RobotObservation, WholeBodyAction
from wbvla_cli.serve import wire

LOOPBACK = "tcp://127.0.0.1:5555"


def _is_loopback(bind: str) -> bool:
    host = bind.split("://", 1)[-1].rsplit(":", 1)[0]
    return bind.startswith(("ipc://", "inproc://")) or host in ("127.0.0.1", "localhost", "[::1]")


class PolicyServer:
    def __init__(self, policy, bind: str = LOOPBACK, secret: bytes | None = None, max_bytes: int = wire.MAX_BYTES,
                 curve: str | Path | None = None):  # fmt: skip
        from wbvla_cli.errors import ConfigError

        if not _is_loopback(bind) and not secret and curve is None:
            raise ConfigError(f"--bind {bind} is not loopback: set a shared secret (WBVLA_SERVE_SECRET) or CURVE keys "
                              "(--curve DIR) so that unauthenticated peers are refused")  # fmt: skip
        self.policy, self.secret, self.max_bytes = policy, secret, max_bytes
        self.meta = metadata(policy)
        self.joints = int(self.meta["joints"])
        self.image_size = int(self.meta["image_size"])
        self.encode = wire.Encoder()
        self.counts: Counter[str] = Counter()
        self.served = 0
        self.started = time.monotonic()
        self.last_infer_ms: float | None = None
        self.session = False
        self.tick: wire.TickReader | None = None  # reads act requests of the layout the last accepted one had
        self.ctx: zmq.Context = zmq.Context.instance()
        self.curve = None
        if curve is not None:
            from wbvla_cli.serve.curve import ServerCurve

            self.curve = ServerCurve(self.ctx, curve)  # before the socket: the authenticator must be running
        self.sock = self.ctx.socket(zmq.ROUTER)
        if self.curve is not None:
            self.curve.apply(self.sock)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.setsockopt(zmq.RCVHWM, 64)
        self.sock.setsockopt(zmq.SNDHWM, 64)
        self.sock.setsockopt(zmq.MAXMSGSIZE, max_bytes + 4096)
        self.sock.setsockopt(zmq.ROUTER_MANDATORY, 0)  # a reply to a vanished peer is dropped, not an error
        self.port = self.sock.bind_to_random_port(bind.rsplit(":", 1)[0]) if bind.endswith(":0") else None
        if self.port is None:
            self.sock.bind(bind)
        self.endpoint = self.sock.getsockopt_string(zmq.LAST_ENDPOINT)

    # ------------------------------------------------------------------ one request
    def handle(self, frames: wire.Frames, t_recv: float | None = None) -> dict[str, Any]:
        """The reply map to one message's frames (never raises on bad input)."""
        t_recv = time.perf_counter() if t_recv is None else t_recv
        if self.tick is not None:  # the every-tick request in the layout of the last one accepted
            fast = self.tick.read(frames)
            if fast is not None:
                self.served += 1
                return {"ok": True, **self._infer(fast[1], t_recv), "id": fast[0]}  # the id last: a layout
        rid = None
        try:
            msg = wire.decode(frames, self.max_bytes)
            rid = msg.get("id")
            if rid is not None and (isinstance(rid, bool) or not isinstance(rid, int)):
                raise wire.WireError("request id is not an int")
            kind = msg.get("kind")
            if kind == "hello":
                out: dict[str, Any] = {"meta": self.meta}
            elif kind == "health":
                out = {"served": self.served, "errors": dict(self.counts), "uptime_s": time.monotonic() - self.started,
                       "last_infer_ms": self.last_infer_ms}  # fmt: skip
            elif kind == "reset":
                self._reset(msg.get("start"))
                out = {}
            elif kind == "act":
                out = self._act(msg.get("obs"), t_recv)
                # the layout this client sends its ticks in, read without the general path from now on
                self.tick = wire.TickReader.learn(frames, self.image_size, self.joints)
            else:
                raise wire.WireError(f"unknown request kind {str(kind)[:40]!r} (hello, health, reset, act)")
        except wire.WireError as e:
            reason = str(e)
            self.counts[_reason_key(reason)] += 1
            return {"ok": False, "id": rid, "error": reason}
        self.served += 1
        return {"ok": True, **out, "id": rid}  # the id last, where a layout (serve/layout.py) expects it

    def _reset(self, start: Any) -> None:
        if not isinstance(start, dict):
            raise wire.WireError("reset needs 'start' (a map)")
        arrays = {k: wire.finite_array(start, k, (ARM_DOF,), (np.float32, np.float64))
                  for k in ("arm_default", "arm_lower", "arm_upper")}  # fmt: skip
        instr, robot = start.get("instruction"), start.get("robot")
        if not isinstance(instr, str) or not 0 < len(instr) <= 512:
            raise wire.WireError("start 'instruction' is not a string of 1 to 512 characters")
        if robot != self.meta["robot"]:
            raise wire.WireError(
                f"start is for robot {str(robot)[:40]!r}, the policy drives {self.meta['robot']!r}"
            )
        try:
            self.policy.reset(EpisodeStart(instr, robot, tuple(self.meta["action_layout"]["arm"]),
                                           arrays["arm_default"], arrays["arm_lower"], arrays["arm_upper"],
                                           wire.finite_float(start, "stance_height"), int(self.meta["image_size"])))  # fmt: skip
        except Exception as e:  # the policy's own refusal (ConfigError) is the client's error
            raise wire.WireError(f"reset refused: {e}") from None
        self.session, self.tick = True, None

    def _act(self, obs: Any, t_recv: float) -> dict[str, Any]:
        if not self.session:
            raise wire.WireError("act before reset")
        return self._infer(wire.check_observation(obs, self.image_size, self.joints), t_recv)

    def _infer(self, o: dict[str, Any], t_recv: float) -> dict[str, Any]:
        t0 = time.perf_counter()
        ro = RobotObservation(o["time"], o["image"], Proprioception(o["joint_pos"], o["joint_vel"], o["base_quat"],
                                                                  o["stance_height"]), o["instruction"])  # fmt: skip
        action, chunk = self.policy.act_chunk(ro)
        t1 = time.perf_counter()
        self.last_infer_ms = (t1 - t0) * 1e3
        rows = WholeBodyAction.stack_wire([action, *chunk])  # the tick's action and its chunk in one call
        return {
            "t_obs": o["time"],
            "action": wire.inline(rows[0]),
            "chunk": wire.inline(rows[1:].astype(np.float32)),
            "timing": {"queue_ms": (t0 - t_recv) * 1e3, "infer_ms": self.last_infer_ms},
        }  # fmt: skip

    # ------------------------------------------------------------------ the loop
    def serve(self, stop: threading.Event | None = None, max_requests: int | None = None) -> None:
        """Answer requests until ``stop`` is set (or ``max_requests`` replies were sent)."""
        n = 0
        self.sock.setsockopt(
            zmq.RCVTIMEO, 50
        )  # wakes to check ``stop``; a blocking recv, no poller per message
        while not (stop is not None and stop.is_set()) and (max_requests is None or n < max_requests):
            try:
                parts = self.sock.recv_multipart(copy=False)  # the image is read in place, not copied
            except zmq.Again:
                continue
            t_recv = time.perf_counter()
            if len(parts) < 2:
                self.counts["malformed envelope"] += 1
                continue
            ident, rest = parts[0], parts[1:]
            try:
                frames = wire.verify(rest, self.secret)
            except wire.WireError as e:
                self.counts[_reason_key(str(e))] += 1
                continue  # unauthenticated: no reply at all
            reply = self.handle(frames, t_recv)
            try:
                self.sock.send_multipart([ident, *wire.sign(self.encode(reply), self.secret)], zmq.NOBLOCK)
            except zmq.Again:
                self.counts["reply dropped (peer not reading)"] += 1
            n += 1

    def close(self) -> None:
        self.sock.close(linger=0)
        if self.curve is not None:
            self.curve.stop()
            self.curve = None


def _reason_key(reason: str) -> str:
    """A counter key: the reason without its numbers and quoted values."""
    import re

    return re.sub(r"'[^']*'|\[[^\]]*\]|\d+", "#", reason)[:80]


def metadata(policy) -> dict[str, Any]:
    """The handshake: what a robot must know before it sends an observation."""
    from wbvla_cli import __version__
    from wbvla_cli.contracts import CONTROL_DT, LMO_RATE_HZ, VLA_RATE_HZ

    m = policy.meta
    return {
        "wire_version": wire.VERSION, "wbvla": __version__, "policy_format": [m.get("format"), m.get("format_version")],
        "robot": m["robot"], "joints": len(policy.robot.actuated_joints), "image_size": int(m["image_size"]),
        "image_layout": m.get("image_layout", "HWC uint8 RGB"), "action_layout": m["action_layout"],
        "action_vector": [[name, n] for name, n in WholeBodyAction.FIELDS],
        "chunk": int(m["chunk"]), "rates_hz": {"vla": VLA_RATE_HZ, "lmo": LMO_RATE_HZ}, "control_dt": CONTROL_DT,
        "max_bytes": wire.MAX_BYTES,
        **({"decoding": policy.decoding} if hasattr(policy, "decoding") else {}),
    }  # fmt: skip
