"""serve on loopback, in one run: wire overhead against raw pyzmq, round trip, loop jitter, watchdog reaction.

    python benchmarks/serve.py --json [--requests 2000] [--loop-seconds 5]

- raw: a DEALER sends the packed bytes of a 224x224x3 observation to a ROUTER thread that echoes 200 bytes
  back (the size of an action reply); ours: the same observation through PolicyClient and PolicyServer (msgpack,
  validation, the reply with its chunk) with a policy that answers a fixed chunk (inference excluded).
  ``overhead_ratio`` = our p50 / raw p50 (target <= 1.3); ``rtt_p99_ms`` ours (target <= 2 ms).
- the 50 Hz robot loop on a robot without physics for --loop-seconds: |period - 20 ms| p99 (target <= 2 ms).
- the watchdog: the server is stopped mid-stream; the time from the last reply's due time (last reply +
  100 ms) to the safe-stand command (target <= 100 ms + one 20 ms period).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from types import SimpleNamespace

import numpy as np
import zmq


class FixedPolicy:
    """A stand-in policy of the finetune layout that answers at once (no model)."""

    def __init__(self, size: int):
        from wbvla_cli.contracts import WholeBodyAction
        from wbvla_cli.robots import registry

        self.robot = registry.get("x2")
        self.meta = {"format": "wbvla-policy", "format_version": 1, "robot": "x2", "image_size": size,
                     "action_layout": {"arm": list(self.robot.arms)}, "chunk": 5}  # fmt: skip
        self.action = WholeBodyAction(np.zeros(14), np.zeros(2), np.array([0.0, 0, 0, 0.7]))

    def reset(self, start) -> None:
        pass

    def act_chunk(self, obs):
        return self.action, [self.action] * 5


def _obs(size: int, joints: int, t: float = 0.0) -> dict:
    rng = np.random.default_rng(0)
    return {"image": rng.integers(0, 255, (size, size, 3), dtype=np.uint8), "joint_pos": np.zeros(joints),
            "joint_vel": np.zeros(joints), "base_quat": np.array([1.0, 0, 0, 0]), "stance_height": 0.7, "time": t,
            "instruction": "pick up the snack bag"}  # fmt: skip


def _pct(x: list[float], q: float) -> float:
    return round(float(np.percentile(np.asarray(x) * 1e3, q)), 3)


def raw_rtt(body: bytes, n: int) -> list[float]:
    ctx = zmq.Context.instance()
    router = ctx.socket(zmq.ROUTER)
    port = router.bind_to_random_port("tcp://127.0.0.1")
    stop = threading.Event()

    def echo():
        while not stop.is_set():
            if router.poll(50):
                ident, _ = router.recv_multipart()
                router.send_multipart([ident, b"\0" * 200])

    t = threading.Thread(target=echo, daemon=True)
    t.start()
    d = ctx.socket(zmq.DEALER)
    d.connect(f"tcp://127.0.0.1:{port}")
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        d.send(body)
        d.recv()
        out.append(time.perf_counter() - t0)
    stop.set()
    t.join()
    d.close(linger=0)
    router.close(linger=0)
    return out


def main(argv: list[str] | None = None) -> int:
    from wbvla_cli.serve import wire
    from wbvla_cli.serve.client import PolicyClient
    from wbvla_cli.serve.robot import RobotLoop
    from wbvla_cli.serve.server import PolicyServer

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--requests", type=int, default=2000)
    ap.add_argument("--loop-seconds", type=float, default=5.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    size = 224
    pol = FixedPolicy(size)
    joints = len(pol.robot.actuated_joints)
    obs = _obs(size, joints)
    body = wire.pack({"kind": "act", "id": 1, "obs": obs})
    raw = raw_rtt(body, args.requests)

    srv = PolicyServer(pol, "tcp://127.0.0.1:0")
    stop = threading.Event()
    th = threading.Thread(target=srv.serve, kwargs={"stop": stop}, daemon=True)
    th.start()
    c = PolicyClient(srv.endpoint, timeout_ms=2000)
    start = {"instruction": "x", "robot": "x2", "arm_default": np.zeros(14), "arm_lower": -np.ones(14),
             "arm_upper": np.ones(14), "stance_height": 0.7}  # fmt: skip
    c.request({"kind": "reset", "start": start})
    ours = []
    for _ in range(args.requests):
        t0 = time.perf_counter()
        c.request({"kind": "act", "obs": obs})
        ours.append(time.perf_counter() - t0)
    c.close()

    class Robot:  # no physics: the loop's own timing
        def start(self):
            from wbvla_cli.contracts import EpisodeStart

            return EpisodeStart(
                "x", "x2", tuple(pol.robot.arms), np.zeros(14), -np.ones(14), np.ones(14), 0.7, size
            )

        def observe(self, with_image):
            from wbvla_cli.contracts import Proprioception, RobotObservation

            return RobotObservation(time.monotonic(), obs["image"] if with_image else None,
                                    Proprioception(np.zeros(joints), np.zeros(joints), np.array([1.0, 0, 0, 0]), 0.7),
                                    "x")  # fmt: skip

        def apply(self, action):
            pass

    loop = RobotLoop(Robot(), PolicyClient(srv.endpoint, timeout_ms=150), watchdog_s=0.1)
    stopped = SimpleNamespace(at=None)

    def kill():
        time.sleep(args.loop_seconds - 1.0)
        stop.set()
        th.join()
        srv.close()
        stopped.at = time.monotonic()

    threading.Thread(target=kill, daemon=True).start()
    stats = loop.run(args.loop_seconds)
    jitter = np.abs(np.asarray(stats.periods_ms[: int((args.loop_seconds - 1.2) * 50)]) - 20.0)
    reaction = stats.past_due_ms[0] if stats.past_due_ms else None  # from the due time of the missing reply
    out = {
        "image": [size, size, 3], "message_bytes": len(body), "requests": args.requests,
        "raw_p50_ms": _pct(raw, 50), "rtt_p50_ms": _pct(ours, 50), "rtt_p99_ms": _pct(ours, 99),
        "overhead_ratio": round(float(np.median(ours) / np.median(raw)), 3),
        "loop_jitter_p99_ms": round(float(np.percentile(jitter, 99)), 3),
        "watchdog_past_due_ms": None if reaction is None else round(reaction, 1),
        "targets": {"overhead_ratio": 1.3, "rtt_p99_ms": 2.0, "loop_jitter_p99_ms": 2.0,
                    "watchdog_past_due_ms": 120.0},
    }  # fmt: skip
    print(json.dumps(out) if args.json else "\n".join(f"{k}: {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
