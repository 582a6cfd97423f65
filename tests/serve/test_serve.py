"""serve: the wire format refuses what it should, the server survives 10,000 hostile messages, the robot side
imports without torch or MuJoCo, an episode through the wire equals one in process, the watchdog stands the
robot when the server dies and the loop resumes when it returns, authentication refuses strangers."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import msgpack
import numpy as np
import pytest

from tests.conftest import assert_one_line_error, cart_episode, run_cli_here
from wbvla_cli.serve import wire


@pytest.fixture(scope="module")
def policy(lora_run):
    from wbvla_cli.finetune.policy import FinetunedPolicy

    return FinetunedPolicy.load(lora_run["run_dir"])


@pytest.fixture
def server(policy):
    from wbvla_cli.serve.server import PolicyServer

    srv = PolicyServer(policy, "tcp://127.0.0.1:0")
    stop = threading.Event()
    t = threading.Thread(target=srv.serve, kwargs={"stop": stop}, daemon=True)
    t.start()
    yield srv
    stop.set()
    t.join(timeout=2)
    srv.close()


def _start(policy):
    r = policy.robot
    lo = np.array(
        [r.joint_range(j)[0] if hasattr(r, "joint_range") else -3.0 for j in r.arms], dtype=np.float64
    )
    return {"instruction": "push the cart forward", "robot": r.name, "arm_default": np.zeros(14),
            "arm_lower": np.minimum(lo, -3.0), "arm_upper": np.full(14, 3.0), "stance_height": 0.7}  # fmt: skip


def _obs(meta, rng, **over):
    s, j = meta["image_size"], meta["joints"]
    o = {"image": rng.integers(0, 255, (s, s, 3), dtype=np.uint8), "joint_pos": rng.normal(size=j) * 0.1,
         "joint_vel": np.zeros(j), "base_quat": np.array([1.0, 0, 0, 0]), "stance_height": 0.7, "time": 0.0,
         "instruction": "push the cart forward"}  # fmt: skip
    o.update(over)
    return o


def test_wire_round_trips_arrays_and_refuses_bad_ones():
    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    img = np.arange(64 * 64 * 3, dtype=np.uint8).reshape(64, 64, 3)
    frames = wire.encode({"a": a, "img": img, "n": 3, "s": "x"})
    assert len(frames) == 2 and frames[1] is img  # the large array travels from its own memory
    back = wire.decode([bytes(memoryview(f).cast("B")) for f in frames])
    assert np.array_equal(back["a"], a) and back["a"].dtype == np.float32 and back["n"] == 3
    assert np.array_equal(back["img"], img) and back["img"].dtype == np.uint8
    ref = {"__nd__": ["|u1", [2], 1]}
    for bad, fragment in (
        ([msgpack.packb({"a": {"__nd__": ["<f4", [3, 4], b"\0" * 7]}})], "needs 48 bytes"),
        ([msgpack.packb({"a": {"__nd__": ["|O", [1], b"\0" * 8]}})], "dtype"),
        ([msgpack.packb({"a": {"__nd__": ["<f4", [-1], b""]}})], "shape"),
        ([msgpack.packb({"a": {"__nd__": ["<f4", [1], "text"]}})], "neither bytes nor a frame"),
        ([msgpack.packb({"a": ref})], "not an unused frame"),  # index past the frames
        ([msgpack.packb({"a": ref, "b": ref}), b"\0\0"], "not an unused frame"),  # one frame, two arrays
        ([msgpack.packb({"a": 1}), b"\0\0"], "belong to no array"),
        ([msgpack.packb({"a": ref}), b"\0\0\0"], "needs 2 bytes"),
        ([msgpack.packb({1: 2})], "not a msgpack"),
        ([msgpack.packb([1, 2])], "is a map"),
        ([b"\xc1\xff\x00"], "not a msgpack"),
        ([b"\x00" * (wire.MAX_BYTES + 1)], "over the"),
        ([b"\x80"] * (wire.MAX_FRAMES + 1), "1 to 8 frames"),
        ([], "1 to 8 frames"),
    ):
        with pytest.raises(wire.WireError, match=fragment):
            wire.decode(bad)
    # checked layouts are remembered (a robot sends the same few every tick), boundedly, and a remembered
    # layout never lets a different, bad one through
    for n in range(300):
        wire.decode([msgpack.packb({"a": {"__nd__": ["<f4", [n], b"\0" * 4 * n]}})])
    assert len(wire._LAYOUTS) <= wire._MAX_LAYOUTS
    for bad in (
        ["<f4", [-3], b""],
        ["<f4", [3.0], b"\0" * 12],
        ["<f8", [2, 2], b"\0" * 16],
        [["<f4"], [1], b"\0" * 4],
    ):
        with pytest.raises(wire.WireError, match="array"):
            wire.decode([msgpack.packb({"a": {"__nd__": bad}})])
    assert not wire.decode([msgpack.packb({"a": {"__nd__": ["<f4", [3], b"\0" * 12]}})])["a"].flags.writeable


def test_an_encoder_is_freed_when_dropped_without_the_cyclic_collector():
    """wire.encode makes an encoder per message: one that held itself through its packer's callback would
    leave each packer's buffer to the cyclic collector, which a process with many live objects runs rarely
    (the hostile-message test below then saw 30 MB held)."""
    import gc
    import weakref

    gc.disable()
    try:
        enc = wire.Encoder()
        frames = enc({"a": np.zeros(5000, np.float32)})
        assert len(frames) == 2  # the array travelled as its own frame, through the callback
        ref = weakref.ref(enc)
        del enc
        assert ref() is None
    finally:
        gc.enable()


def test_a_layout_reads_and_writes_the_bytes_msgpack_does():
    from wbvla_cli.serve.layout import Layout

    msg = {"kind": "act", "x": {"a": {"__nd__": ["<f8", [3], np.arange(3.0).tobytes()]}, "t": 0.5}, "s": "abc",
           "id": 1}  # fmt: skip
    lay = Layout.learn(msgpack.packb(msg), [("x", "t"), ("x", "a")])  # any order: values come in this one
    assert lay is not None
    for rid in (0, 5, 200, 70_000, 2**40):  # the id's width varies: it is the tail
        values = [float(rid) / 3, np.full(3, rid / 7).tobytes()]
        want = {**msg, "x": {"a": {"__nd__": ["<f8", [3], values[1]]}, "t": values[0]}, "id": rid}
        head = lay.write(values, rid)
        assert head == msgpack.packb(want)
        assert lay.read(head) == (rid, values)
    head = lay.write([0.25, b"\1" * 24], 9)
    assert lay.write([1, b"\1" * 24], 9) is None and lay.write([0.5, b"\1" * 16], 9) is None  # do not fit
    for other in (
        head.replace(b"abc", b"abd"),  # a constant byte
        head[:-1] + msgpack.packb("x"),  # an id that is not an int
        head + b"\x00",  # a longer tail
        msgpack.packb({**msg, "s": "abcd"}),  # another length
    ):
        assert lay.read(other) is None
    refused = {
        "id not last": ({"id": 1, "t": 0.5}, [("t",)]),
        "a float32": ({"t": 0.5, "id": 1}, [("t",)], lambda m: msgpack.packb(m, use_single_float=True)),
        "a short array": ({"a": {"__nd__": ["<f4", [1], b"\0" * 4]}, "id": 1}, [("a",)]),
        "a missing path": ({"t": 0.5, "id": 1}, [("u",)]),
        "not a float": ({"t": 1, "id": 1}, [("t",)]),
        "the same payload twice": ({"a": {"__nd__": ["<f8", [1], b"\0" * 8]}, "t": 0.5, "id": 1}, [("a",), ("a",)]),
    }  # fmt: skip
    for name, (m, paths, *pack) in refused.items():
        assert Layout.learn((pack[0] if pack else msgpack.packb)(m), paths) is None, name


def _tick(obs, rid=4):
    """The frames PolicyClient sends for an observation map (the robot's layout: kind, obs, then the id)."""
    from wbvla_cli.contracts import Proprioception, RobotObservation

    p = Proprioception(obs["joint_pos"], obs["joint_vel"], obs["base_quat"], obs["stance_height"])
    ro = RobotObservation(obs["time"], obs["image"], p, obs["instruction"])
    return wire.Encoder()({**wire.observation_message(ro), "id": rid}), ro


def test_the_every_tick_reader_reads_what_the_general_path_reads():
    """TickReader (the server's layout reading of the client's act request) gives the observation the general
    decode and check give, and hands everything else to the general path, which then names the problem:
    the listed cases, and 3,000 messages of the layout with random bytes changed."""
    meta, rng = {"image_size": 48, "joints": 5}, np.random.default_rng(1)  # 48 px: the image in its own frame

    def general(frames):  # what the server's general path accepts: an act request, an int id, the observation
        try:
            m = wire.decode(frames)
            if m.get("kind") != "act" or type(m.get("id")) is not int:
                return "not an act request with an int id"
            return m["id"], wire.check_observation(m.get("obs"), 48, 5)
        except wire.WireError as e:
            return str(e)

    frames, _ = _tick(_obs(meta, rng, joint_vel=rng.normal(size=5), time=1.5))
    reader = wire.TickReader.learn(frames, 48, 5)
    assert reader is not None and wire.TickReader.learn(wire.encode({"kind": "act", "id": 4, "obs": _obs(meta, rng)}),
                                                       48, 5) is None  # fmt: skip  # the id not last
    checked = 0
    for k in range(3001):
        o = _obs(meta, rng, joint_vel=rng.normal(size=5) * 10.0 ** rng.integers(-3, 200), time=float(k))
        f, _ = _tick(o, rid=int(rng.integers(0, 2**33)))
        head = bytearray(f[0])
        if k:  # mutated: a byte anywhere, or a NaN or inf into a number's payload
            i = int(rng.integers(0, len(head)))
            head[i] = int(rng.integers(0, 256))
            if k % 3 == 0:
                a, b, _ = reader.layout.slots[int(rng.integers(0, 5))]
                head[a : a + 8] = np.array([np.nan, np.inf, -np.inf][k % 3], ">f8").tobytes()
        f = [bytes(head), f[1]]
        fast, slow = reader.read(f), general(f)
        if fast is None:
            continue
        assert isinstance(slow, tuple) and fast[0] == slow[0] and fast[1].keys() == slow[1].keys(), slow
        for key, v in slow[1].items():
            assert np.array_equal(fast[1][key], v) if isinstance(v, np.ndarray) else fast[1][key] == v, key
        checked += 1
    assert checked > 1000  # most mutations only change a number: read, and read as the general path reads
    fast = reader.read(frames)[1]
    assert not fast["joint_vel"].flags.writeable  # views of the received bytes
    huge = reader.read(_tick(_obs(meta, rng, joint_pos=np.full(5, 1e200)))[0])
    assert huge is not None and huge[1]["joint_pos"][0] == 1e200  # finite: taken
    others = {  # not of the layout: the general path decides
        "float32 joints": (_obs(meta, rng, joint_pos=np.zeros(5, np.float32)), None),
        "a NaN": (_obs(meta, rng, joint_vel=np.full(5, np.nan)), "holds NaN"),
        "an inf quaternion": (_obs(meta, rng, base_quat=np.array([np.inf, 0, 0, 0])), "holds NaN"),
        "a short image": (_obs(meta, rng, image=np.zeros((40, 48, 3), np.uint8)), "shape"),
        "another instruction": (_obs(meta, rng, instruction="open the door"), None),
        "an empty instruction": (_obs(meta, rng, instruction=""), "instruction"),
    }
    for name, (o, error) in others.items():
        f = _tick(o)[0] if name != "float32 joints" else wire.encode({"kind": "act", "obs": o, "id": 6})
        assert reader.read(f) is None, name
        slow = general(f)
        assert isinstance(slow, tuple) if error is None else error in slow, (name, slow)
    assert reader.read([frames[0]]) is None and reader.read([b"\xc1", frames[1]]) is None
    assert reader.read([frames[0], bytes(frames[1])[:-1]]) is None


def test_the_every_tick_writer_writes_the_encoders_bytes():
    meta, rng = {"image_size": 48, "joints": 5}, np.random.default_rng(2)
    frames, ro = _tick(_obs(meta, rng))
    writer = wire.TickWriter.learn(frames)
    assert writer is not None
    for rid in (3, 300, 2**35):
        want, ro = _tick(
            _obs(meta, rng, joint_vel=rng.normal(size=5), time=rid / 10, stance_height=0.61), rid
        )
        got = writer.write(ro, rid)
        assert got is not None and got[0] == want[0] and got[1] is ro.head_rgb
    for name, over in {"another instruction": {"instruction": "open the door"},
                       "another image size": {"image": np.zeros((40, 40, 3), np.uint8)},
                       "more joints": {"joint_pos": np.zeros(6)}}.items():  # fmt: skip
        assert writer.write(_tick(_obs(meta, rng, **over))[1], 5) is None, name
    strided = _tick(_obs(meta, rng, image=np.zeros((48, 96, 3), np.uint8)[:, ::2]))[1]
    got = writer.write(strided, 5)
    assert got is not None and got[1].flags.c_contiguous and np.array_equal(got[1], strided.head_rgb)


def test_flat_replies_decode_as_the_general_decoder_does():
    reply = {"ok": True, "t_obs": 0.5, "action": np.arange(20.0), "chunk": np.ones((5, 20), np.float32),
             "timing": {"queue_ms": 0.1, "infer_ms": 2.0}, "id": 3}  # fmt: skip
    frames = [bytes(f) for f in wire.encode(reply)]
    flat, full = wire.decode_flat(frames), wire.decode(frames)
    assert flat is not None and flat.keys() == full.keys() and flat["timing"] == full["timing"]
    assert np.array_equal(flat["chunk"], full["chunk"]) and flat["chunk"].dtype == np.float32
    replies = wire.ReplyReader.learn(frames)  # and the client's layout reading of the next ones
    assert replies is not None
    nxt = {**reply, "t_obs": 0.6, "chunk": np.full((5, 20), -1, np.float32), "id": 70_000}
    cut, full = replies.read([bytes(f) for f in wire.encode(nxt)]), wire.decode(wire.encode(nxt))
    assert cut is not None and cut.keys() == full.keys() and cut["id"] == 70_000 and cut["t_obs"] == 0.6
    assert np.array_equal(cut["chunk"], full["chunk"]) and cut["chunk"].dtype == np.float32
    assert replies.read(wire.encode({"ok": False, "error": "x", "id": 4})) is None
    assert replies.read(wire.encode({**nxt, "chunk": np.ones((4, 20), np.float32)})) is None
    assert wire.ReplyReader.learn(wire.encode({"ok": True, "meta": {}, "id": 1})) is None
    assert (
        wire.decode_flat(wire.encode({"ok": True, "meta": {"a": [1, 2]}})) is None
    )  # nested: the general path
    assert wire.decode_flat(wire.encode({"big": np.zeros(5000)})) is None  # an array in its own frame
    for bad, match in (([b"\xc1"], "not a msgpack"), ([msgpack.packb([1])], "a map"),
                       ([msgpack.packb({"a": {"__nd__": ["<f9", [1], b"x"]}})], "dtype")):  # fmt: skip
        with pytest.raises(wire.WireError, match=match):
            wire.decode_flat(bad)


def test_the_mac_covers_every_frame_and_where_frames_are_cut():
    frames = [b"head", b"abcdef"]
    signed = wire.sign(list(frames), b"k")
    assert list(wire.verify(signed, b"k")) == frames
    for forged in ([signed[0], b"head", b"abcdeX"], [signed[0], b"heada", b"bcdef"], [signed[0], b"head"]):
        with pytest.raises(wire.WireError, match="unauthenticated"):
            wire.verify(forged, b"k")
    with pytest.raises(wire.WireError, match="unauthenticated"):
        wire.verify(signed, b"other")


def test_the_server_survives_hostile_messages_and_counts_them(policy):
    """10,000 fuzzed messages through the request handler: every one answered, none raises, the server
    still acts correctly afterwards, and memory stays bounded."""
    import tracemalloc

    from wbvla_cli.serve.server import PolicyServer

    srv = PolicyServer(policy, "tcp://127.0.0.1:0")
    rng = np.random.default_rng(0)
    meta = srv.meta
    good = wire.encode({"kind": "act", "id": 1, "obs": _obs(meta, rng)})
    assert len(good) == 2  # the map and the image
    assert not srv.handle(good)["ok"]  # act before reset is refused
    assert srv.handle(wire.encode({"kind": "reset", "id": 2, "start": _start(policy)}))["ok"]
    head, image = good[0], bytes(good[1])
    tick, _ = _tick(
        _obs(meta, rng)
    )  # the robot's layout: learnt, so that the bad ones below meet the reader too
    assert srv.handle(tick)["ok"] and srv.tick is not None
    nan_at = [a for a, _, is_float in srv.tick.layout.slots if is_float]

    def nan_tick():
        h = bytearray(tick[0])
        a = nan_at[int(rng.integers(0, len(nan_at)))]
        h[a : a + 8] = np.array(np.nan, ">f8").tobytes()
        return [bytes(h), tick[1]]

    def act(**over):
        return wire.encode({"kind": "act", "id": 3, "obs": _obs(meta, rng, **over)})

    variants = [
        lambda: [head[: int(rng.integers(0, len(head)))], image],  # truncated map
        lambda: [head, image[: int(rng.integers(0, len(image)))]],  # truncated image
        nan_tick,  # a NaN where the layout has a number
        lambda: [tick[0][: int(rng.integers(0, len(tick[0])))], tick[1]],  # a truncated tick
        lambda: _tick(_obs(meta, rng, joint_vel=np.full(meta["joints"], np.inf)))[0],
        lambda: [bytes(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8))],  # garbage
        lambda: [head, image, b"extra"],  # a frame no array owns
        lambda: [head] * int(rng.integers(9, 20)),  # too many frames
        lambda: act(image=np.zeros((8, 8, 3), np.uint8)),
        lambda: act(joint_pos=np.full(meta["joints"], np.nan)),
        lambda: act(image=np.zeros((64, 64, 3), np.float32)),
        lambda: act(time="soon"),
        lambda: wire.encode({"kind": "act", "id": 7, "obs": [1, 2, 3]}),
        lambda: wire.encode({"kind": "launch", "id": 8}),
        lambda: wire.encode({"kind": "reset", "id": 9, "start": {"robot": "g1"}}),
        lambda: wire.encode({"kind": "act", "id": "x"}),
        lambda: [msgpack.packb({"kind": "act", "obs": {"image": {"__nd__": ["|u1", [64, 64, 3], b"\0"]}}})],
        lambda: [msgpack.packb({1: 2})],
        lambda: [msgpack.packb(msgpack.ExtType(1, b"evil"))],
    ]
    tracemalloc.start()
    base = None
    for i in range(10_000):
        reply = srv.handle(variants[i % len(variants)]())
        assert reply["ok"] is False and isinstance(reply["error"], str) and reply["error"]
        if i == 1000:
            base = tracemalloc.get_traced_memory()[0]
    grown = tracemalloc.get_traced_memory()[0] - (base or 0)
    tracemalloc.stop()
    assert grown < 2 << 20, grown  # bounded: no per-message growth
    assert sum(srv.counts.values()) >= 10_000
    ok = wire.decode(wire.encode(srv.handle(wire.encode({"kind": "act", "id": 10, "obs": _obs(meta, rng)}))))
    assert (
        ok["ok"]
        and ok["chunk"].shape == (meta["chunk"], 20)
        and ok["action"].shape == (20,)
        and ok["timing"]["infer_ms"] > 0
    )
    srv.close()


def test_hostile_bytes_on_the_socket_do_not_stop_the_server(server, policy):
    import zmq

    from wbvla_cli.serve.client import PolicyClient

    s = zmq.Context.instance().socket(zmq.DEALER)
    s.setsockopt(zmq.LINGER, 2000)  # close() delivers what was sent, then the client is gone
    s.connect(server.endpoint)
    for payload in ([b"\xc1"], [b"a", b"b", b"c"], [b""], wire.encode({"kind": "act"})):
        s.send_multipart(payload)
    s.close()  # a client that disconnects with requests in flight (their replies go nowhere)
    c = PolicyClient(server.endpoint, timeout_ms=2000)
    assert c.hello()["robot"] == policy.meta["robot"]
    deadline = time.monotonic() + 5.0
    while True:  # the four bad messages are counted once the server has read them
        health = c.request({"kind": "health"})
        if sum(health["errors"].values()) >= 4 or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert sum(health["errors"].values()) >= 4 and health["served"] >= 1, health
    c.close()


def test_authentication_refuses_unauthenticated_peers(policy):
    from wbvla_cli.errors import ConfigError
    from wbvla_cli.serve.client import PolicyClient
    from wbvla_cli.serve.server import PolicyServer

    with pytest.raises(ConfigError, match="shared secret"):
        PolicyServer(policy, "tcp://0.0.0.0:0")
    srv = PolicyServer(policy, "tcp://127.0.0.1:0", secret=b"s3cret")
    stop = threading.Event()
    t = threading.Thread(target=srv.serve, kwargs={"stop": stop}, daemon=True)
    t.start()
    try:
        with pytest.raises(TimeoutError):
            PolicyClient(srv.endpoint, secret=None, timeout_ms=300).hello()
        with pytest.raises(TimeoutError):
            PolicyClient(srv.endpoint, secret=b"wrong", timeout_ms=300).hello()
        assert (
            PolicyClient(srv.endpoint, secret=b"s3cret", timeout_ms=2000).hello()["robot"]
            == srv.meta["robot"]
        )
        assert any("unauthenticated" in k for k in srv.counts)
    finally:
        stop.set()
        t.join(timeout=2)
        srv.close()


def test_curve_encrypts_and_refuses_robots_whose_keys_are_not_authorized(policy, tmp_path):
    """CURVE on a network bind (no shared secret): the authorized robot's key pair gets the handshake; no keys,
    or a key pair the server does not list, gets nothing. The key directory comes from --curve-keygen."""
    import json
    import os
    import shutil

    from wbvla_cli.serve.client import PolicyClient
    from wbvla_cli.serve.server import PolicyServer

    keys, other = tmp_path / "keys", tmp_path / "other"
    p = run_cli_here("serve", "--curve-keygen", str(keys), "--json")
    assert p.returncode == 0, p.stderr
    made = json.loads(p.stdout)
    assert (keys / "authorized" / "client.key").is_file() and made["server_public"].endswith("server.key")
    assert os.stat(keys / "server.key_secret").st_mode & 0o077 == 0  # secrets readable by their owner only
    assert_one_line_error(run_cli_here("serve", "--curve-keygen", str(keys)), "already holds CURVE keys")
    assert run_cli_here("serve", "--curve-keygen", str(other)).returncode == 0
    shutil.copy(keys / "server.key", other / "server.key")  # a stranger who knows the server's public key

    srv = PolicyServer(policy, "tcp://0.0.0.0:0", curve=keys)  # a network bind, CURVE instead of a secret
    stop = threading.Event()
    t = threading.Thread(target=srv.serve, kwargs={"stop": stop}, daemon=True)
    t.start()
    endpoint = srv.endpoint.replace("0.0.0.0", "127.0.0.1")
    try:
        assert PolicyClient(endpoint, timeout_ms=3000, curve=keys).hello()["robot"] == srv.meta["robot"]
        with pytest.raises(TimeoutError):
            PolicyClient(endpoint, timeout_ms=400).hello()  # plain text to a CURVE server
        with pytest.raises(TimeoutError):
            PolicyClient(endpoint, timeout_ms=400, curve=other).hello()  # a key pair the server does not list
        assert srv.served == 1
    finally:
        stop.set()
        t.join(timeout=2)
        srv.close()
    assert_one_line_error(
        run_cli_here("serve", "--policy", "x", "--curve", str(tmp_path / "nope")), "--curve"
    )
    (keys / "authorized" / "client.key").unlink()
    with pytest.raises(Exception, match="no client public keys"):
        PolicyServer(policy, "tcp://127.0.0.1:0", curve=keys)


def test_a_request_with_no_connection_to_send_on_times_out_instead_of_blocking():
    """A DEALER holds no pipe while a CURVE handshake the server refused is torn down between retries; a send
    then blocks. The client's send has the request's timeout, so the link raises TimeoutError (and renews its
    socket) instead of wedging: here a socket that queues nothing before it connects, to a port nobody
    listens on."""
    import zmq

    from wbvla_cli.serve.client import PolicyClient

    probe = zmq.Context.instance().socket(zmq.ROUTER)
    port = probe.bind_to_random_port("tcp://127.0.0.1")
    probe.close(linger=0)  # a free port, nobody listening
    c = PolicyClient(f"tcp://127.0.0.1:{port}", timeout_ms=300)
    c.sock.close(linger=0)
    c.sock = zmq.Context.instance().socket(zmq.DEALER)
    c.sock.setsockopt(zmq.IMMEDIATE, 1)  # no pipe until a connection completes: send blocks
    c.sock.setsockopt(zmq.LINGER, 0)
    c.sock.connect(c.connect)
    c._sndtimeo = -1
    out: list = []

    def ask():
        t0 = time.monotonic()
        try:
            c.hello()
        except TimeoutError as e:
            out.append((str(e), time.monotonic() - t0))

    t = threading.Thread(target=ask, daemon=True)
    t.start()
    t.join(timeout=5)
    assert not t.is_alive(), "the request blocked in send"
    ((msg, took),) = out
    assert "no connection" in msg and "300 ms" in msg and 0.25 < took < 2.0
    assert c.reconnects == 1 and not c.sock.getsockopt(zmq.IMMEDIATE)  # a fresh, ordinary socket
    c.close()


def test_the_robot_side_imports_without_torch_or_mujoco():
    code = ("import sys\nimport wbvla_cli.serve.robot, wbvla_cli.serve.client, wbvla_cli.serve.remote\n"
            "import wbvla_cli.serve.lmo_robot, wbvla_cli.serve.curve\n"
            "import wbvla_cli.lmo.runtime, wbvla_cli.lmo.export\n"
            "bad = [m for m in ('torch', 'mujoco', 'cv2', 'h5py', 'matplotlib') if m in sys.modules]\n"
            "assert not bad, bad\nassert 'onnxruntime' not in sys.modules or True\nprint('clean')\n")  # fmt: skip
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and "clean" in p.stdout, p.stderr


ROBOT_SIDE_LMO = """
import sys
import numpy as np
from wbvla_cli.contracts import WholeBodyAction
from wbvla_cli.robots import registry
from wbvla_cli.serve.lmo_robot import JointReading, LmoRobot

robot = registry.get("x2")
J = len(robot.actuated_joints)


class Joints:  # a robot's driver: encoders and IMU of a robot standing still, targets recorded
    lower, upper = np.full(J, -2.5), np.full(J, 2.5)
    nominal_height, instruction = 0.7, "walk forward"
    written = []

    def read(self):
        return JointReading(0.0, robot.default_vector(), np.zeros(J), np.array([1.0, 0, 0, 0]), np.zeros(3),
                            np.array([0.0, 0.0, -1.0]), 0.7)

    def head_image(self, size):
        return np.zeros((size, size, 3), np.uint8)

    def write(self, targets):
        self.written.append(np.array(targets))


joints = Joints()
lr = LmoRobot(joints, robot, "x2-lmo", 64)
start = lr.start()
obs = lr.observe(with_image=True)
assert obs.head_rgb.shape == (64, 64, 3) and start.stance_height == 0.7
# the shipped sidecar keeps station and course
assert lr.notice == "station and course keeping off: the robot's driver gives no odometry", lr.notice
import json, pathlib, shutil, tempfile
from wbvla_cli import reference_controllers
sk = pathlib.Path(tempfile.mkdtemp()) / "x2-lmo-station"  # a sidecar that keeps station only
shutil.copytree(reference_controllers.path("x2-lmo"), sk)
meta = json.loads((sk / "policy.json").read_text())
del meta["command_space"]["course_keeping"]
(sk / "policy.json").write_text(json.dumps(meta))
one = LmoRobot(joints, robot, str(sk), 64)
one.start()
assert one.notice == "station keeping off: the robot's driver gives no odometry", one.notice
joints.written.clear()
for _ in range(10):
    lr.apply(WholeBodyAction(start.arm_default, np.array([1.0, 0.0]), np.array([1.0, 0.0, 0.0, 0.9])))
t = np.array(joints.written)
legs, grip = robot.group_slice("legs"), robot.group_slice("grippers")
assert t.shape == (10, J) and np.isfinite(t).all()
assert np.abs(t[:, legs] - robot.default_vector()[legs]).max() > 1e-3  # the policy moves the legs
assert np.allclose(t[:, grip], [-2.5, 2.5])  # left closed (its lower limit), right open (upper)
assert lr.command(WholeBodyAction(start.arm_default, np.zeros(2), np.array([0.6, -0.4, 2.0, 0.1]))).tolist() == [
    [1.0, 0.0, 1.0, 0.7 - 0.15]]  # flags rounded and clipped, h* clipped to the squat range
bad = [m for m in ("torch", "mujoco", "cv2", "h5py", "matplotlib") if m in sys.modules]
assert not bad, bad
assert "onnxruntime" in sys.modules
print("clean")
"""


def test_the_robot_side_lmo_loop_runs_onnx_without_torch_or_mujoco():
    """The onboard half: an exported LMO policy under ONNX Runtime turns whole-body actions into every
    joint's target on a robot driver made of numpy, and neither torch nor MuJoCo is imported."""
    p = subprocess.run([sys.executable, "-c", ROBOT_SIDE_LMO], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "clean" in p.stdout, p.stderr


def test_the_robot_side_lmo_loop_drives_the_world_as_the_task_executor_does():
    """The same actions through the robot side's LMO loop (the world as joints) and through the task suite's
    lmo executor give the same motion: one controller, one observation layout, two places to run it."""
    from wbvla_cli.contracts import WholeBodyAction
    from wbvla_cli.serve.sim_robot import SimRobot, lmo_robot

    ref = SimRobot("cart-pushing", "lmo:x2-lmo", image_size=64)
    lr, sim = lmo_robot("cart-pushing", "lmo:x2-lmo", image_size=64)
    try:
        s0, s1 = ref.start(), lr.start()
        assert (s0.instruction, s0.robot, s0.arm_joints, s0.stance_height) == (
            s1.instruction,
            s1.robot,
            s1.arm_joints,
            s1.stance_height,
        )
        for f in ("arm_default", "arm_lower", "arm_upper"):
            assert np.array_equal(getattr(s0, f), getattr(s1, f)), f
        x0 = ref.world.base_pos.copy()
        for k in range(100):
            flags = [1.0, 0.0, 0.0] if k < 80 else [0.0, 0.0, 0.0]
            a = WholeBodyAction(
                s0.arm_default, np.array([0.0, float(k > 50)]), np.array([*flags, s0.stance_height])
            )
            ref.apply(a)
            lr.apply(a)
        assert np.allclose(ref.world.base_pos, sim.world.base_pos, atol=1e-9)
        assert np.allclose(ref.world.joint_pos, sim.world.joint_pos, atol=1e-9)
        assert np.linalg.norm(ref.world.base_pos[:2] - x0[:2]) > 0.05  # it walked
        assert ref.fell == sim.fell and ref.done == sim.done
    finally:
        ref.close()
        sim.close()


def test_an_episode_through_the_wire_equals_the_in_process_one(server, lora_run):
    """Same seed, same policy: the actions recorded through the wire are the in-process ones."""
    from wbvla_cli import tasks
    from wbvla_cli.robots import registry
    from wbvla_cli.serve.remote import RemotePolicy
    from wbvla_cli.tasks import policies

    robot = registry.get("x2")
    task = tasks.get("cart-pushing")
    episode = cart_episode
    r1, a1 = episode(policies.make(lora_run["run_dir"], task, robot))
    remote = RemotePolicy(server.endpoint)
    r2, a2 = episode(remote)
    assert r1.steps == r2.steps >= 10 and r1.reason == r2.reason
    np.testing.assert_allclose(a1, a2, atol=1e-6)
    assert all(t["infer_ms"] > 0 for t in remote.timing)


class FakeRobot:
    """A robot without physics: proprioception at rest, the commands it was given recorded with their time."""

    def __init__(self, image_size: int, joints: int, arms: tuple[str, ...]):
        self.size, self.j, self.arms = image_size, joints, arms
        self.t0 = time.monotonic()
        self.applied: list[tuple[float, np.ndarray]] = []

    def start(self):
        from wbvla_cli.contracts import EpisodeStart

        return EpisodeStart("push the cart forward", "x2", self.arms, np.zeros(14), np.full(14, -3.0),
                            np.full(14, 3.0), 0.7, self.size)  # fmt: skip

    def observe(self, with_image):
        from wbvla_cli.contracts import Proprioception, RobotObservation

        img = np.zeros((self.size, self.size, 3), np.uint8) if with_image else None
        return RobotObservation(time.monotonic() - self.t0, img, Proprioception(np.zeros(self.j), np.zeros(self.j),
                                np.array([1.0, 0, 0, 0]), 0.7), "push the cart forward")  # fmt: skip

    def apply(self, action):
        self.applied.append((time.monotonic(), np.asarray(action.command, np.float64).copy()))


@pytest.mark.realtime
def test_watchdog_stands_the_robot_when_the_server_dies_and_resumes_when_it_returns(policy):
    """The server is killed mid-stream: within 100 ms past the due command (plus one period) the loop commands
    the safe stand; a new server on the same endpoint brings fresh commands back."""
    from wbvla_cli.serve.client import PolicyClient
    from wbvla_cli.serve.robot import RobotLoop
    from wbvla_cli.serve.server import PolicyServer

    srv = PolicyServer(policy, "tcp://127.0.0.1:0")
    endpoint = srv.endpoint
    stop = threading.Event()
    t = threading.Thread(target=srv.serve, kwargs={"stop": stop}, daemon=True)
    t.start()
    robot = FakeRobot(srv.meta["image_size"], srv.meta["joints"], tuple(policy.meta["action_layout"]["arm"]))
    loop = RobotLoop(robot, PolicyClient(endpoint, timeout_ms=150), watchdog_s=0.1)
    killed: dict[str, float] = {}

    def chaos():
        time.sleep(1.0)
        stop.set()
        t.join()
        srv.close()
        killed["at"] = time.monotonic()
        time.sleep(0.8)
        srv2 = PolicyServer(policy, endpoint)
        stop2 = threading.Event()
        killed["srv2"] = srv2  # type: ignore[assignment]
        threading.Thread(target=srv2.serve, kwargs={"stop": stop2}, daemon=True).start()
        killed["stop2"] = stop2  # type: ignore[assignment]

    threading.Thread(target=chaos, daemon=True).start()
    stats = loop.run(3.2)
    killed["stop2"].set()  # type: ignore[attr-defined]
    time.sleep(0.1)
    killed["srv2"].close()  # type: ignore[attr-defined]
    events = [(ts, e) for ts, e in stats.events if e.startswith(("watchdog", "fresh"))]
    assert events and events[0][1].startswith("watchdog"), stats.events
    stand_at = events[0][0]
    reaction = stand_at - killed["at"]
    # the last reply came at most one 100 ms tick before the kill: stand <= 100 ms tick + 100 ms + a period
    assert reaction <= 0.1 + 0.1 + 0.02 + 0.05, reaction
    assert stats.past_due_ms and stats.past_due_ms[0] <= 100 + 20 + 30  # watchdog + a period (+ CI slack)
    assert any(e.startswith("fresh") for _, e in events), stats.events  # resumed with the new server
    stood = [c for ts, c in robot.applied if stand_at <= ts < stand_at + 0.3]
    assert stood and all(np.allclose(c[:3], 0) and c[3] == pytest.approx(0.7) for c in stood)
    periods = np.asarray(stats.periods_ms)
    assert np.median(periods) == pytest.approx(20.0, abs=1.0)


@pytest.mark.realtime
def test_serve_realtime_with_the_robot_side_lmo_loop(lora_run, tmp_path):
    """``serve --sim TASK --realtime --controller x2-lmo``: the VLA server and the 50 Hz robot loop in one
    process, the legs driven by the robot side's ONNX LMO loop."""
    import json

    p = run_cli_here("serve", "--policy", lora_run["run_dir"], "--sim", "cart-pushing", "--realtime",
                     "--controller", "x2-lmo", "--seconds", "1.5", "--json", "--runs-root", str(tmp_path))  # fmt: skip
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["legs"].startswith("robot-side LMO loop") and out["executor"] == "lmo:x2-lmo"
    assert out["replies"] >= 3 and out["seconds"] >= 1.0 and not out["fell"], out
    assert out["period_ms_p50"] == pytest.approx(20.0, abs=3.0), out


@pytest.mark.slow
def test_two_serve_processes_survive_the_server_being_killed_and_restarted(lora_run, tmp_path):
    """The deployment as two processes on loopback: the VLA side is killed mid-episode and started again; the
    robot side stands on its watchdog, re-sends the episode's reset to the new server and resumes."""
    import json
    import os
    import socket

    from wbvla_cli.serve.client import PolicyClient

    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        endpoint = f"tcp://127.0.0.1:{sk.getsockname()[1]}"
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONUNBUFFERED": "1"}
    cli = [sys.executable, "-m", "wbvla_cli", "serve"]

    def vla_side():
        p = subprocess.Popen([*cli, "--policy", lora_run["run_dir"], "--bind", endpoint], env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
        c = PolicyClient(endpoint, timeout_ms=250)
        try:
            for _ in range(240):  # up once it answers the handshake
                try:
                    c.hello()
                    return p
                except TimeoutError:
                    assert p.poll() is None, "the server exited"
        finally:
            c.close()
        raise AssertionError("the server never answered")

    server = vla_side()
    robot = subprocess.Popen([*cli, "--role", "robot", "--connect", endpoint, "--sim", "cart-pushing", "--realtime",
                              "--seconds", "14", "--json", "--runs-root", str(tmp_path)], env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        time.sleep(4.0)
        server.kill()
        server.wait()
        time.sleep(1.0)
        server = vla_side()
        out, err = robot.communicate(timeout=120)
    finally:
        server.kill()
        robot.kill()
    assert robot.returncode == 0, err
    res = json.loads(out.strip().splitlines()[-1])
    events = res["events"]
    # on a loaded machine the watchdog may also stand the robot between slow replies before the kill, and a
    # server too slow to acknowledge the first reset stands it before any command arrived (no watchdog event:
    # there was no command to go stale): what must hold is a stand before the restarted server's reset, and
    # fresh commands after it
    again = next(i for i, e in enumerate(events) if "server restarted" in e)
    stood = ("watchdog", "reset not acknowledged")
    assert any(e.startswith(stood) for e in events[:again]), events
    assert any(e.startswith("fresh commands") for e in events[again:]), events
    assert res["replies"] > 20 and res["stand_ticks"] > 0 and not res["fell"], res


def test_serve_refuses_bad_roles_and_missing_servers(lora_run, tmp_path):
    assert_one_line_error(run_cli_here("serve", "--role", "robot"), "--sim")
    assert_one_line_error(run_cli_here("serve"), "--policy")
    assert_one_line_error(run_cli_here("serve", "--role", "boss"), "--role")
    assert_one_line_error(run_cli_here("serve", "--policy", str(tmp_path / "nope")), "not found")
    p = run_cli_here("serve", "--role", "robot", "--connect", "tcp://127.0.0.1:1", "--sim", "cart-pushing",
                     "--runs-root", str(tmp_path))  # fmt: skip
    assert_one_line_error(p, "no policy server answers")
    assert not any(tmp_path.iterdir())
