"""serve on loopback, in one run: wire overhead against raw pyzmq, round trip, loop jitter, watchdog reaction.

    python benchmarks/serve.py --json [--requests 3000] [--loop-seconds 5]

Both servers run in their own process, as on a robot (the VLA on its workstation, the loop onboard).

- raw: a DEALER sends the frames of a 224x224x3 observation message (the bytes ours sends) to a ROUTER process
  that answers with as many bytes as our reply; ours: the same observation through PolicyClient.act and
  PolicyServer (encoding, validation against the metadata, the reply with its chunk) with a policy that answers
  a fixed chunk (inference excluded). All clients send copied frames, as PolicyClient does. The two alternate request by request, so machine noise falls on both
  alike. ``overhead_ratio`` = our p50 / raw p50 (target <= 1.3); ``rtt_p99_ms`` ours (target <= 2 ms).
- ``minimal_codec_ratio``: the same exchange with the least a msgpack protocol does in Python (pack and unpack
  the maps, view the arrays, a finiteness check; no validation, no policy), in a third process, alternating
  with the other two: the floor the interpreter sets under ours on this machine.
- the 50 Hz robot loop on a robot without physics for --loop-seconds: |period - 20 ms| p99 (target <= 2 ms).
- ``protocol_cpu_us``: the protocol's own CPU time per request (encode, decode and validate, reply), measured
  in this process without sockets, back to back (hot caches) and, for the server's part, once per 0.3 ms as
  in the round trip (``server_handle_after_0.3ms_idle``): what the overhead over raw pyzmq is made of.
- the watchdog: the server process is killed mid-stream; the time from the last reply's due time (last reply +
  100 ms) to the safe-stand command (target <= 100 ms + one 20 ms period).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import threading
import time

import numpy as np
import zmq

SIZE = 224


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


def _robot_obs(obs: dict):
    """The observation as the robot loop holds it (it sends ``wire.observation_message`` of it every tick)."""
    from wbvla_cli.contracts import Proprioception, RobotObservation

    p = Proprioception(obs["joint_pos"], obs["joint_vel"], obs["base_quat"], obs["stance_height"])
    return RobotObservation(obs["time"], obs["image"], p, obs["instruction"])


def _start() -> dict:
    return {"instruction": "x", "robot": "x2", "arm_default": np.zeros(14), "arm_lower": -np.ones(14),
            "arm_upper": np.ones(14), "stance_height": 0.7}  # fmt: skip


def _pct(x: list[float], q: float) -> float:
    return round(float(np.percentile(np.asarray(x) * 1e3, q)), 3)


def ours_server(endpoints) -> None:
    from wbvla_cli.serve.server import PolicyServer

    srv = PolicyServer(FixedPolicy(SIZE), "tcp://127.0.0.1:0")
    endpoints.put(srv.endpoint)
    srv.serve()


def raw_server(endpoints, reply_bytes: int) -> None:
    router = zmq.Context.instance().socket(zmq.ROUTER)
    port = router.bind_to_random_port("tcp://127.0.0.1")
    endpoints.put(f"tcp://127.0.0.1:{port}")
    reply = b"\0" * reply_bytes
    while True:  # the same socket calls as ours, without the protocol
        parts = router.recv_multipart(copy=False)
        router.send_multipart([parts[0], reply], zmq.NOBLOCK)


def minimal_server(endpoints, size: int, joints: int) -> None:
    """The least a msgpack protocol does per request in Python (no validation, no policy): unpack the map,
    view the arrays, check finiteness, pack a reply of our reply's layout. The floor under ours."""
    import msgpack

    router = zmq.Context.instance().socket(zmq.ROUTER)
    port = router.bind_to_random_port("tcp://127.0.0.1")
    endpoints.put(f"tcp://127.0.0.1:{port}")
    act, chunk = np.zeros(20).tobytes(), np.zeros((5, 20), np.float32).tobytes()
    while True:
        parts = router.recv_multipart(copy=False)
        m = msgpack.unpackb(parts[1], raw=False)
        o = m["obs"]
        image = np.ndarray((size, size, 3), np.uint8, parts[2])
        v = np.frombuffer(b"".join([o[k]["__nd__"][2] for k in ("joint_pos", "joint_vel", "base_quat")]))
        ok = bool(np.isfinite(v).all()) and image.shape[0] == size
        reply = {"ok": ok, "id": m["id"], "t_obs": o["time"], "action": {"__nd__": ["<f8", [20], act]},
                 "chunk": {"__nd__": ["<f4", [5, 20], chunk]}, "timing": {"queue_ms": 0.0, "infer_ms": 0.0}}  # fmt: skip
        router.send_multipart([parts[0], msgpack.packb(reply)], zmq.NOBLOCK)


def minimal_request(sock, obs: dict, rid: int) -> None:
    """The client's half of the floor: pack the observation map by hand, unpack the reply, view its arrays."""
    import msgpack

    nd = {
        k: {"__nd__": ["<f8", [len(obs[k])], obs[k].tobytes()]}
        for k in ("joint_pos", "joint_vel", "base_quat")
    }
    img = {"__nd__": ["|u1", list(obs["image"].shape), 1]}
    m = {"kind": "act", "id": rid, "obs": {**nd, "image": img, "stance_height": obs["stance_height"],
                                           "time": obs["time"], "instruction": obs["instruction"]}}  # fmt: skip
    sock.send_multipart([msgpack.packb(m), obs["image"]])
    r = msgpack.unpackb(sock.recv(), raw=False)
    np.frombuffer(r["action"]["__nd__"][2], np.float64), np.frombuffer(r["chunk"]["__nd__"][2], np.float32)


def protocol_cpu_us(obs: dict, joints: int, n: int = 2000) -> dict[str, float]:
    """Per-request CPU time (us) of the protocol's own work, in this process without sockets: the client's
    encoding, the server's decoding, validation and reply, the client's decoding of the reply."""
    from wbvla_cli.serve import wire
    from wbvla_cli.serve.server import PolicyServer

    srv = PolicyServer(FixedPolicy(SIZE), "tcp://127.0.0.1:0")
    srv.handle(wire.encode({"kind": "reset", "start": _start()}))
    robs, enc = _robot_obs(obs), wire.Encoder()  # each side keeps one encoder, as client and server do
    frames = enc({**wire.observation_message(robs), "id": 1})
    writer = wire.TickWriter.learn(frames)  # the client writes every later tick in this layout
    srv.handle(frames)  # the general path, which learns the layout the server reads the next ones in
    reply = srv.handle(frames)
    assert reply["ok"] and writer is not None and srv.tick is not None, reply
    rf = srv.encode(reply)
    replies = wire.ReplyReader.learn(rf)  # and the client reads the replies in theirs
    assert replies is not None
    parts = {"encode_request": lambda: writer.write(robs, 7), "server_handle": lambda: srv.handle(frames),
             "encode_reply": lambda: srv.encode(reply), "decode_reply": lambda: replies.read(rf)}  # fmt: skip
    out: dict[str, float] = {}
    for name, f in parts.items():
        for _ in range(200):
            f()
        t0 = time.perf_counter()
        for _ in range(n):
            f()
        out[name] = round((time.perf_counter() - t0) / n * 1e6, 1)
    out["total"] = round(sum(out.values()), 1)
    # the same work as a server does it: once per round trip, after waiting for the next request (here a sleep
    # of one raw round trip, 0.3 ms): the interpreter's code and data are no longer in the caches
    cold = []
    for _ in range(min(n, 1000)):
        time.sleep(3e-4)
        t0 = time.perf_counter()
        srv.handle(frames)
        cold.append(time.perf_counter() - t0)
    out["server_handle_after_0.3ms_idle"] = round(float(np.median(cold[100:])) * 1e6, 1)
    srv.close()
    return out


def main(argv: list[str] | None = None) -> int:
    from wbvla_cli.serve import wire
    from wbvla_cli.serve.client import PolicyClient
    from wbvla_cli.serve.robot import RobotLoop

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--requests", type=int, default=3000)
    ap.add_argument("--loop-seconds", type=float, default=5.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    mp_ctx = mp.get_context("spawn")
    pol = FixedPolicy(SIZE)
    joints = len(pol.robot.actuated_joints)
    obs = _obs(SIZE, joints)
    q = mp_ctx.Queue()
    ours_p = mp_ctx.Process(target=ours_server, args=(q,), daemon=True)
    ours_p.start()
    c = PolicyClient(q.get(timeout=60), timeout_ms=2000)
    c.request({"kind": "reset", "start": _start()})
    reply_bytes = sum(
        len(memoryview(f).cast("B")) for f in wire.encode(c.request({"kind": "act", "obs": obs}))
    )
    raw_p = mp_ctx.Process(target=raw_server, args=(q, reply_bytes), daemon=True)
    raw_p.start()
    d = zmq.Context.instance().socket(zmq.DEALER)
    d.connect(q.get(timeout=60))
    min_p = mp_ctx.Process(target=minimal_server, args=(q, SIZE, joints), daemon=True)
    min_p.start()
    m = zmq.Context.instance().socket(zmq.DEALER)
    m.connect(q.get(timeout=60))
    robs = _robot_obs(obs)
    frames = wire.encode({**wire.observation_message(robs), "id": 1})
    same = wire.encode({"kind": "act", "obs": obs, "id": 1})  # the robot's message is the plain map's bytes
    assert [bytes(memoryview(f)) for f in frames] == [bytes(memoryview(f)) for f in same]
    raw, ours, floor = [], [], []
    for i in range(args.requests + 200):  # alternating; the first 200 of each warm up
        t0 = time.perf_counter()
        d.send_multipart(frames)  # copied, as PolicyClient sends
        d.recv()
        t1 = time.perf_counter()
        c.act(robs)  # what the robot loop sends every tick
        t2 = time.perf_counter()
        minimal_request(m, obs, i)
        t3 = time.perf_counter()
        if i >= 200:
            raw.append(t1 - t0)
            ours.append(t2 - t1)
            floor.append(t3 - t2)
    c.close()
    d.close(linger=0)
    m.close(linger=0)
    raw_p.kill()
    min_p.kill()

    class Robot:  # no physics: the loop's own timing
        def start(self):
            from wbvla_cli.contracts import EpisodeStart

            return EpisodeStart(
                "x", "x2", tuple(pol.robot.arms), np.zeros(14), -np.ones(14), np.ones(14), 0.7, SIZE
            )

        def observe(self, with_image):
            from wbvla_cli.contracts import Proprioception, RobotObservation

            return RobotObservation(time.monotonic(), obs["image"] if with_image else None,
                                    Proprioception(np.zeros(joints), np.zeros(joints), np.array([1.0, 0, 0, 0]), 0.7),
                                    "x")  # fmt: skip

        def apply(self, action):
            pass

    loop = RobotLoop(Robot(), PolicyClient(c.connect, timeout_ms=150), watchdog_s=0.1)

    def kill():
        time.sleep(args.loop_seconds - 1.0)
        ours_p.kill()  # the VLA process dies mid-stream

    threading.Thread(target=kill, daemon=True).start()
    stats = loop.run(args.loop_seconds)
    jitter = np.abs(np.asarray(stats.periods_ms[: int((args.loop_seconds - 1.2) * 50)]) - 20.0)
    reaction = stats.past_due_ms[0] if stats.past_due_ms else None  # from the due time of the missing reply
    out = {
        "image": [SIZE, SIZE, 3], "message_bytes": sum(len(memoryview(f).cast("B")) for f in frames),
        "frames": len(frames), "requests": args.requests,
        "raw_p50_ms": _pct(raw, 50), "raw_p99_ms": _pct(raw, 99), "rtt_p50_ms": _pct(ours, 50),
        "rtt_p99_ms": _pct(ours, 99), "overhead_ratio": round(float(np.median(ours) / np.median(raw)), 3),
        "minimal_codec_ratio": round(float(np.median(floor) / np.median(raw)), 3),
        "loop_jitter_p99_ms": round(float(np.percentile(jitter, 99)), 3),
        "watchdog_past_due_ms": None if reaction is None else round(reaction, 1),
        "protocol_cpu_us": protocol_cpu_us(obs, joints),
        "targets": {"overhead_ratio": 1.3, "rtt_p99_ms": 2.0, "loop_jitter_p99_ms": 2.0,
                    "watchdog_past_due_ms": 120.0},
    }  # fmt: skip
    print(json.dumps(out) if args.json else "\n".join(f"{k}: {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
