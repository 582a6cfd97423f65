"""The robot side: the 50 Hz loop, the latest-command buffer, latency compensation and the watchdog.

Two threads. The **control loop** (50 Hz, this thread) reads the robot, picks the action due now from the
latest chunk and applies it; every fifth tick it offers an observation (with the head image) to the link.
The **link** (10 Hz) sends the newest offered observation to the policy server and stores the reply; it
reconnects with exponential back-off when the server is gone. The queue between them holds one observation:
a slow server makes the link skip observations, never pile them up.

Latency compensation: a chunk answers the observation taken at ``t_obs``; its entry i is the action for
``t_obs + i / 10 s``, so at time t the loop executes entry ``floor((t - t_obs) * 10)`` (the last one past the
chunk's end). Watchdog: when no reply has arrived for ``1 / 10 s + watchdog`` (default 100 ms past due), the
loop commands a safe stand (locomotion flags zero, the stance height nominal, the arms held where they were
last commanded) and says so; it resumes when a fresh reply comes.

Imports numpy, pyzmq and msgpack only (the robot's own interface brings what it needs).
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from wbvla_cli.contracts import (
    LMO_RATE_HZ,
    VLA_RATE_HZ,
    WIRE_DIM,
    EpisodeStart,
    RobotObservation,
    WholeBodyAction,
)
from wbvla_cli.serve import wire


class Robot(Protocol):
    """What the loop needs of a robot (a real one, or the task suite's MuJoCo world)."""

    def start(self) -> EpisodeStart: ...

    def observe(self, with_image: bool) -> RobotObservation: ...

    def apply(self, action: WholeBodyAction) -> None:
        """One 50 Hz control period: the arm targets and grippers, and the LMO controller on the command."""
        ...


@dataclass
class Chunk:
    t_obs: float  # robot time of the observation it answers
    received: float  # monotonic time it arrived
    actions: list[WholeBodyAction]


class LatestCommand:
    """The newest chunk, shared between the link and the control loop."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._chunk: Chunk | None = None

    def put(self, chunk: Chunk) -> None:
        with self._lock:
            if self._chunk is None or chunk.t_obs >= self._chunk.t_obs:
                self._chunk = chunk

    def get(self) -> Chunk | None:
        with self._lock:
            return self._chunk


def due(chunk: Chunk, t_robot: float, vla_hz: float = VLA_RATE_HZ) -> WholeBodyAction:
    """The chunk's action for robot time ``t_robot`` (latency compensation)."""
    i = int(np.floor(max(0.0, t_robot - chunk.t_obs) * vla_hz + 1e-9))
    return chunk.actions[min(i, len(chunk.actions) - 1)]


def stand(last: WholeBodyAction | None, start: EpisodeStart) -> WholeBodyAction:
    """The safe stand: no locomotion, nominal height, arms held at their last targets (or the default pose)."""
    arm = np.asarray(start.arm_default if last is None else last.arm, np.float64)
    grip = np.zeros(2) if last is None else np.asarray(last.gripper, np.float64)
    return WholeBodyAction(arm.copy(), grip.copy(), np.array([0.0, 0.0, 0.0, start.stance_height]))


@dataclass
class LoopStats:
    periods_ms: list[float] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)  # (monotonic time, what happened)
    link_errors: int = 0
    replies: int = 0
    stand_ticks: int = 0
    past_due_ms: list[float] = field(default_factory=list)  # per watchdog stand: ms past the due command

    def say(self, what: str, log: Callable[[str], None] | None) -> None:
        self.events.append((time.monotonic(), what))
        if log is not None:
            log(what)


def _actions(chunk: Any) -> list[WholeBodyAction]:
    rows = np.asarray(chunk, np.float64)
    if rows.ndim != 2 or len(rows) == 0:
        raise ValueError(f"reply chunk has shape {rows.shape}; expected (chunk, {WIRE_DIM})")
    return [WholeBodyAction.from_wire(row) for row in rows]


class Link(threading.Thread):
    """Sends the newest observation, stores the reply; reconnects with back-off when the server is gone."""

    def __init__(self, client, latest: LatestCommand, stats: LoopStats, log=None, max_backoff_s: float = 1.0,
                 reset: dict[str, Any] | None = None):  # fmt: skip
        super().__init__(daemon=True)
        self.client, self.latest, self.stats, self.log = client, latest, stats, log
        self.reset = reset  # sent again when a restarted server has no episode
        self.inbox: queue.Queue[RobotObservation] = queue.Queue(maxsize=1)
        self.stop = threading.Event()
        self.max_backoff_s = max_backoff_s

    def offer(self, obs: RobotObservation) -> None:
        try:
            self.inbox.get_nowait()  # the older observation is dropped: only the newest matters
        except queue.Empty:
            pass
        self.inbox.put_nowait(obs)

    def run(self) -> None:
        from wbvla_cli.serve.client import ServerError

        backoff = 0.05
        while not self.stop.is_set():
            try:
                obs = self.inbox.get(timeout=0.05)
            except queue.Empty:
                continue
            try:
                reply = self.client.act(obs)
                self.latest.put(Chunk(float(reply["t_obs"]), time.monotonic(), _actions(reply["chunk"])))
                self.stats.replies += 1
                backoff = 0.05
            except (TimeoutError, ServerError, KeyError, ValueError) as e:
                self.stats.link_errors += 1
                if isinstance(e, ServerError) and "before reset" in str(e) and self.reset is not None:
                    try:  # a restarted server: the episode starts again there
                        self.client.request(self.reset)
                        self.stats.say("link: the server restarted; episode reset sent", self.log)
                        continue
                    except (TimeoutError, ServerError) as e2:
                        e = e2
                self.stats.say(f"link: {e}; retrying in {backoff:.2f} s", self.log)
                self.stop.wait(backoff)
                backoff = min(self.max_backoff_s, backoff * 2)


class RobotLoop:
    def __init__(self, robot: Robot, client, watchdog_s: float = 0.1, log: Callable[[str], None] | None = None,
                 rate_hz: float = LMO_RATE_HZ, vla_hz: float = VLA_RATE_HZ, realtime: bool = True):  # fmt: skip
        self.robot, self.client, self.log = robot, client, log
        self.watchdog_s, self.rate_hz, self.vla_hz, self.realtime = watchdog_s, rate_hz, vla_hz, realtime
        self.latest = LatestCommand()
        self.stats = LoopStats()

    def run(self, seconds: float, until: Callable[[], bool] | None = None) -> LoopStats:
        from wbvla_cli.serve.client import ServerError

        start = self.robot.start()
        if note := getattr(self.robot, "notice", None):
            self.stats.say(note, self.log)
        reset = wire.start_message(start)
        try:
            self.client.request(reset)
        except (TimeoutError, ServerError) as e:
            self.stats.say(f"reset not acknowledged ({e}); standing until the server answers", self.log)
        link = Link(self.client, self.latest, self.stats, self.log, reset=reset)
        link.start()
        period = 1.0 / self.rate_hz
        per_obs = max(1, round(self.rate_hz / self.vla_hz))
        stale_after = 1.0 / self.vla_hz + self.watchdog_s
        standing, last = False, None
        t0 = time.monotonic()
        prev = t0
        n = int(round(seconds * self.rate_hz))
        try:
            for k in range(n):
                if self.realtime:  # sleep to the tick's deadline (no drift: deadlines from t0)
                    deadline = t0 + k * period
                    while (left := deadline - time.monotonic()) > 0:
                        time.sleep(min(left, 0.002) if left > 0.002 else 0)
                now = time.monotonic()
                if k:
                    self.stats.periods_ms.append((now - prev) * 1e3)
                prev = now
                obs = self.robot.observe(with_image=k % per_obs == 0)
                if k % per_obs == 0:
                    link.offer(obs)
                chunk = self.latest.get()
                fresh = chunk is not None and now - chunk.received <= stale_after
                if fresh:
                    assert chunk is not None
                    action = due(chunk, obs.time, self.vla_hz)
                    last = action
                    if standing:
                        standing = False
                        self.stats.say("fresh commands: resuming", self.log)
                else:
                    if not standing and chunk is not None:
                        self.stats.past_due_ms.append(1e3 * (now - chunk.received - 1.0 / self.vla_hz))
                        self.stats.say(f"watchdog: no command for {1e3 * (now - chunk.received):.0f} ms; safe stand",
                                       self.log)  # fmt: skip
                    standing = standing or chunk is not None
                    action = stand(last, start)
                    self.stats.stand_ticks += 1
                self.robot.apply(action)
                if until is not None and until():
                    break
        finally:
            link.stop.set()
            link.join(timeout=2.0)
        return self.stats
