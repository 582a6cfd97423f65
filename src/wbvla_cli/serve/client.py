"""The robot side's link to the policy server: a DEALER socket, one request at a time, a receive timeout
that is applied, and a fresh socket after a timeout (so a lost reply never wedges the link).
Imports numpy, pyzmq and msgpack only."""

from __future__ import annotations

import itertools
import os
import time
from typing import Any

import zmq

from wbvla_cli.serve import wire

SECRET_ENV = "WBVLA_SERVE_SECRET"


def secret_from_env() -> bytes | None:
    """The shared secret, from the environment (never a command-line argument: process lists show those)."""
    s = os.environ.get(SECRET_ENV, "")
    return s.encode() if s else None


def connect_from_env(connect: str, timeout_ms: int = 1000) -> PolicyClient:
    """A client with the shared secret and the CURVE key directory the environment gives (if any)."""
    from wbvla_cli.serve.curve import curve_from_env

    return PolicyClient(connect, secret_from_env(), timeout_ms=timeout_ms, curve=curve_from_env())


class ServerError(RuntimeError):
    """The server answered with an error (its text names the problem)."""


class PolicyClient:
    def __init__(self, connect: str, secret: bytes | None = None, timeout_ms: int = 1000,
                 max_bytes: int = wire.MAX_BYTES, curve: str | os.PathLike | None = None):  # fmt: skip
        self.connect, self.secret, self.timeout_ms, self.max_bytes = (
            connect,
            secret,
            int(timeout_ms),
            max_bytes,
        )
        self.curve = curve  # a CURVE key directory (serve/curve.py), or None
        self.ctx: zmq.Context = zmq.Context.instance()
        self.sock: zmq.Socket | None = None
        self.ids = itertools.count(1)
        self.encode = wire.Encoder()
        self.writer: wire.TickWriter | None = None  # writes act requests in the layout of the last one
        self.replies: wire.ReplyReader | None = None  # reads act replies of the layout of the last one read
        self.reconnects = 0
        self._open()

    def _open(self) -> None:
        if self.sock is not None:
            self.sock.close(linger=0)
        s = self.ctx.socket(zmq.DEALER)
        s.setsockopt(zmq.LINGER, 0)
        s.setsockopt(zmq.SNDHWM, 4)
        s.setsockopt(zmq.RCVHWM, 4)
        s.setsockopt(zmq.MAXMSGSIZE, self.max_bytes + 4096)
        if self.curve is not None:
            from wbvla_cli.serve.curve import apply_client

            apply_client(s, self.curve)
        s.connect(self.connect)
        self.sock, self._rcvtimeo, self._sndtimeo = s, -1, -1

    def request(self, msg: dict[str, Any], timeout_ms: int | None = None) -> dict[str, Any]:
        """Send one request and wait for its reply; TimeoutError after the timeout (the socket is renewed).

        The send has the same timeout: a DEALER with no connection to send on (a CURVE handshake the server
        refused, torn down between retries) blocks in send, which would wedge the link for ever."""
        rid = next(self.ids)
        return self._exchange(self.encode({**msg, "id": rid}), rid, timeout_ms)

    def act(self, obs: Any, timeout_ms: int | None = None) -> dict[str, Any]:
        """``request(wire.observation_message(obs))`` for a :class:`~wbvla_cli.contracts.RobotObservation`,
        the same bytes, written in the layout of the last act request when it fits (``wire.TickWriter``)."""
        rid = next(self.ids)
        frames = self.writer.write(obs, rid) if self.writer is not None else None
        if frames is None:
            frames = self.encode({**wire.observation_message(obs), "id": rid})
            self.writer = wire.TickWriter.learn(frames)
        return self._exchange(frames, rid, timeout_ms)

    def _exchange(self, frames: list[Any], rid: int, timeout_ms: int | None) -> dict[str, Any]:
        assert self.sock is not None
        limit_ms = wait_ms = self.timeout_ms if timeout_ms is None else int(timeout_ms)
        t0 = time.monotonic()
        deadline = t0 + wait_ms / 1e3
        if wait_ms != self._sndtimeo:
            self.sock.setsockopt(zmq.SNDTIMEO, wait_ms)
            self._sndtimeo = wait_ms
        try:
            # copied into zmq's message: for a 150 KB image a copy is faster than zero-copy, whose release
            # wakes pyzmq's garbage-collector thread once per message (benchmarks/serve.py, docs/serve.md)
            self.sock.send_multipart(wire.sign(frames, self.secret))
        except zmq.Again:
            self.reconnects += 1
            self._open()
            raise TimeoutError(
                f"no connection to {self.connect} took the request within {limit_ms} ms"
            ) from None
        if spent_ms := int((time.monotonic() - t0) * 1e3):  # a send that waited: less is left
            wait_ms = max(1, limit_ms - spent_ms)
        while True:
            if wait_ms != self._rcvtimeo:  # a blocking receive with a timeout: no poller per request
                self.sock.setsockopt(zmq.RCVTIMEO, wait_ms)
                self._rcvtimeo = wait_ms
            try:
                parts = self.sock.recv_multipart()
            except zmq.Again:
                self.reconnects += 1
                self._open()
                raise TimeoutError(f"no reply from {self.connect} within {limit_ms} ms") from None
            wait_ms = max(1, int((deadline - time.monotonic()) * 1e3))  # what is left, if this one was not it
            try:
                got = wire.verify(parts, self.secret)
                reply = self.replies.read(got) if self.replies is not None else None
                if reply is None:  # not of the last act reply's layout: read in full, and learn its layout
                    reply = wire.decode_flat(got, self.max_bytes) or wire.decode(got, self.max_bytes)
                    if reply.get("ok") is True and "chunk" in reply:
                        self.replies = wire.ReplyReader.learn(got)
            except wire.WireError:
                continue  # not a reply of this server: dropped
            if reply.get("id") != rid:
                continue  # a late reply to an earlier, timed-out request
            if not reply.get("ok"):
                raise ServerError(str(reply.get("error", "the server answered with an error")))
            return reply

    def hello(self) -> dict[str, Any]:
        return self.request({"kind": "hello"})["meta"]

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close(linger=0)
            self.sock = None


def fetch_meta(connect: str, timeout_ms: int = 3000) -> dict[str, Any]:
    """The handshake of the server at ``connect``; a one-line ConfigError when none answers."""
    from wbvla_cli.errors import ConfigError

    c = connect_from_env(connect, timeout_ms)
    try:
        return c.hello()
    except (TimeoutError, ServerError) as e:
        raise ConfigError(f"no policy server answers at {connect} ({e})") from None
    finally:
        c.close()
