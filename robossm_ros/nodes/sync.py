"""Pairing the latest camera and joint-state samples into one observation (ROS-free, unit-tested).

The policy node feeds every converted message into :class:`ObservationSync` and asks it, on each
control tick (real time) or on each message (lockstep), whether there is an observation to answer.
Keeping this logic free of rclpy lets the tests drive it with plain numbers.

Two policies, one class:

- real time: the latest sample of each input; all must be younger than ``max_age_ns`` (no action
  from stale data) and stamped at most ``max_future_ns`` ahead of now (answered, a sample stamped 0.45 s
  ahead would become the watermark and silently block the valid observations after it), and the
  observation (stamped with the *oldest* of its parts: an observation is as old as its oldest input)
  must be newer than the last one answered, so a slow camera never makes the recurrent policy step
  twice on the same frame.
- lockstep: the three inputs must carry the *same* stamp (the sim bridge stamps one simulator step
  with one stamp); each stamp is answered exactly once, and a re-sent observation that was already
  answered is reported as a ``repeat`` so the node re-sends its cached action instead of stepping the
  policy again. Age is not checked: in lockstep the simulator, not the wall clock, is the time base.
  A sample older than the last answered observation can never be answered: :meth:`ObservationSync.put`
  returns why it was dropped, so the node can say so (log and diagnostics) instead of dropping it
  silently.

Messages the node could not convert are reported with :meth:`ObservationSync.dropped`: until a valid one
of that input comes, a "missing" or "stale" result says that its messages are being dropped and why (e.g. a
``crop_box`` larger than the frames drops every frame, and the diagnostics say so rather than "no message yet").
"""
from __future__ import annotations

from collections import OrderedDict, deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

INPUTS = ("agentview", "wrist", "joint_states")
NS_PER_S = 1_000_000_000
MAX_FUTURE_NS = 20_000_000
"""Real time: how far ahead of the node's clock a stamp may be (clock jitter between two processes on one
host is far below this; more means unsynchronised clocks). Kept below one 20 Hz period so that an
accepted early stamp can never hold back the next observation."""


@dataclass
class TakeResult:
    """What :meth:`ObservationSync.take` found.

    kind: "new" (answer ``values``), "repeat" (re-send the action for ``stamp_ns``), "wait" (nothing
    new yet), "missing" (an input never arrived), "stale" (an input is older than the bound).
    """

    kind: str
    stamp_ns: int = -1
    values: dict[str, Any] = field(default_factory=dict)
    detail: str = ""


class ObservationSync:
    """Latest-sample store for the observation inputs.

    Args:
        max_age_ns: staleness bound in real-time mode (ignored in lockstep).
        lockstep: pair by identical stamps and answer each stamp once.
        inputs: input names (default: the two cameras and joint_states).
        history: samples kept per input in lockstep (a few: the bridge has one observation in flight).
        max_future_ns: real time: a sample stamped further ahead of now is not answered ("stale").
    """

    def __init__(self, max_age_ns: int, lockstep: bool = False, inputs: tuple[str, ...] = INPUTS,
                 history: int = 8, max_future_ns: int = MAX_FUTURE_NS):
        if max_age_ns <= 0:
            raise ValueError(f"max_age_ns must be > 0, got {max_age_ns}")
        if max_future_ns < 0:
            raise ValueError(f"max_future_ns must be >= 0, got {max_future_ns}")
        self.max_age_ns = int(max_age_ns)
        self.max_future_ns = int(max_future_ns)
        self.dropped_old = 0  # lockstep: samples older than the last answered observation
        self.lockstep = lockstep
        self.inputs = tuple(inputs)
        self.history = history
        self.watermark_ns = -1  # stamp of the last observation answered (kept across resets)
        # input -> (messages dropped since its last valid one, the latest reason); kept across resets: a
        # new episode does not mend a camera
        self._drops: dict[str, tuple[int, str]] = {}
        self.reset()

    def reset(self) -> None:
        """Forget buffered samples (new episode). The watermark stays, so samples of the previous
        episode that arrive late are never answered."""
        self._latest: dict[str, tuple[int, Any]] = {}
        self._by_stamp: dict[str, OrderedDict[int, Any]] = {n: OrderedDict() for n in self.inputs}
        self._repeat: set[str] = set()  # inputs re-sent with the answered stamp (lockstep)

    def put(self, name: str, stamp_ns: int, value: Any) -> str | None:
        """Store one converted sample of input ``name`` with its header stamp.

        Returns:
            None, or (lockstep) why the sample was dropped: it is older than the last answered
            observation, so it can never be answered.
        """
        if name not in self.inputs:
            raise KeyError(f"unknown observation input {name!r}; expected one of {self.inputs}")
        stamp_ns = int(stamp_ns)
        self._drops.pop(name, None)
        # the most recently *received* sample is the latest: if its stamp is old, the input is stale
        self._latest[name] = (stamp_ns, value)
        if self.lockstep:
            if stamp_ns == self.watermark_ns:
                self._repeat.add(name)
            elif stamp_ns > self.watermark_ns:
                buf = self._by_stamp[name]
                buf[stamp_ns] = value
                while len(buf) > self.history:
                    buf.popitem(last=False)
            else:
                self.dropped_old += 1
                return (f"{name} stamped {stamp_ns / NS_PER_S:.3f} s is older than the last answered observation "
                        f"({self.watermark_ns / NS_PER_S:.3f} s): dropped (a late message of an earlier step or "
                        f"episode, or a clock that went back)")
        return None

    def dropped(self, name: str, reason: str) -> None:
        """Note that a message of input ``name`` could not be used (malformed, or unusable, e.g. a crop box
        larger than the frame), and why: "missing" and "stale" results say so until a valid one comes."""
        if name not in self.inputs:
            raise KeyError(f"unknown observation input {name!r}; expected one of {self.inputs}")
        count, _ = self._drops.get(name, (0, ""))
        self._drops[name] = (count + 1, str(reason))

    def _dropping(self, name: str) -> str:
        count, reason = self._drops[name]
        return f"every {name} message dropped ({count} since its last valid one): {reason}"

    def take(self, now_ns: int) -> TakeResult:
        """Return the observation to answer now, or why there is none (see :class:`TakeResult`)."""
        return self._take_lockstep() if self.lockstep else self._take_realtime(int(now_ns))

    # ------------------------------------------------------------------------------------ internals
    def _take_realtime(self, now_ns: int) -> TakeResult:
        missing = [n for n in self.inputs if n not in self._latest]
        if missing:
            return TakeResult("missing", detail=self._missing_detail(missing))
        stale = []
        for n in self.inputs:
            age = now_ns - self._latest[n][0]
            if age > self.max_age_ns:
                stale.append(f"{n} is {age / NS_PER_S:.2f} s old" + (f" ({self._dropping(n)})" if n in self._drops
                                                                     else ""))
            elif age < -self.max_future_ns:
                stale.append(f"{n} is stamped {-age / NS_PER_S:.3f} s in the future (more than "
                             f"{self.max_future_ns / NS_PER_S:.3f} s: clock mismatch?)")
        if stale:
            return TakeResult("stale", detail="; ".join(stale) + f" (bound {self.max_age_ns / NS_PER_S:.2f} s)")
        stamp = min(self._latest[n][0] for n in self.inputs)
        if stamp <= self.watermark_ns:
            return TakeResult("wait", stamp_ns=stamp, detail="no observation newer than the last answered")
        self.watermark_ns = stamp
        return TakeResult("new", stamp_ns=stamp, values={n: self._latest[n][1] for n in self.inputs})

    def _take_lockstep(self) -> TakeResult:
        common = set(self._by_stamp[self.inputs[0]])
        for n in self.inputs[1:]:
            common &= set(self._by_stamp[n])
        common = {s for s in common if s > self.watermark_ns}
        if common:
            stamp = max(common)  # the bridge waits on its latest observation only
            values = {n: self._by_stamp[n][stamp] for n in self.inputs}
            self.watermark_ns = stamp
            self._repeat.clear()
            for buf in self._by_stamp.values():  # older stamps can never be answered now
                for s in [s for s in buf if s <= stamp]:
                    del buf[s]
            return TakeResult("new", stamp_ns=stamp, values=values)
        if len(self._repeat) == len(self.inputs):  # the whole observation came again
            self._repeat.clear()
            return TakeResult("repeat", stamp_ns=self.watermark_ns)
        have = {n: sorted(self._by_stamp[n]) for n in self.inputs}
        lacking = [n for n in self.inputs if not have[n]]
        if any(n in self._drops for n in lacking):  # it will not come: say why
            return TakeResult("missing", detail=self._missing_detail(lacking))
        if not any(have.values()):
            return TakeResult("wait", detail="waiting for the next observation")
        return TakeResult("wait", detail="incomplete observation: waiting for " + ", ".join(lacking or ["matching stamps"]))

    def _missing_detail(self, missing: list[str]) -> str:
        never = [n for n in missing if n not in self._drops]
        parts = ["no message yet on " + ", ".join(never)] if never else []
        return "; ".join(parts + [self._dropping(n) for n in missing if n in self._drops])


STATS_WINDOW = 200
"""Values a :class:`RollingStats` keeps by default: policy_node's latency diagnostics cover its last 200 steps."""


class RollingStats:
    """Window of recent values with percentiles (step latency, control period)."""

    def __init__(self, window: int = STATS_WINDOW):
        self._values: deque[float] = deque(maxlen=window)

    def add(self, value: float) -> None:
        self._values.append(float(value))

    def __len__(self) -> int:
        return len(self._values)

    def percentile(self, q: float) -> float:
        """q-th percentile (0-100) of the window; NaN when empty."""
        return float(np.percentile(np.fromiter(self._values, float), q)) if self._values else float("nan")


class RateMeter:
    """Achieved rate from event times over a sliding time window (seconds)."""

    def __init__(self, window_s: float = 5.0):
        self.window_ns = int(window_s * NS_PER_S)
        self._times: deque[int] = deque()

    def tick(self, now_ns: int) -> None:
        self._times.append(int(now_ns))
        self._trim(int(now_ns))

    def rate_hz(self, now_ns: int) -> float:
        """Events per second over the window ending now (0 when fewer than two events)."""
        self._trim(int(now_ns))
        if len(self._times) < 2:
            return 0.0
        span = self._times[-1] - self._times[0]
        return (len(self._times) - 1) * NS_PER_S / span if span > 0 else 0.0

    def _trim(self, now_ns: int) -> None:
        while self._times and self._times[0] < now_ns - self.window_ns:
            self._times.popleft()
