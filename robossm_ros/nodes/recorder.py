"""Recording a demonstration live from the topics (ROS-free, unit-tested).

While someone teleoperates the robot, or a demo bag is played onto the topics, the policy node feeds
every observation and action message it sees into :class:`DemoRecorder`. On stop, each action is
paired with, per stream, the latest sample stamped at or before the action's stamp: an action
answers the observation with its stamp (the contract; bags and the sim bridge stamp them equal), and
a teleoperation command answers whatever was last seen. The result is an :class:`Episode` that is
folded into the prompt exactly like a demonstration read from a bag.
"""
from __future__ import annotations

import bisect

import numpy as np

from robossm_ros.data.episode import Episode, EpisodeInfo

STREAMS = ("agentview", "wrist", "joint_states")


class DemoRecorder:
    """Buffers stamped samples between :meth:`start` and :meth:`stop`.

    Args:
        max_steps: cap on buffered actions (and samples per stream), so a forgotten recording cannot
            exhaust memory; further messages are counted in ``dropped`` and ignored.
    """

    def __init__(self, max_steps: int = 5000):
        if max_steps <= 0:
            raise ValueError(f"max_steps must be > 0, got {max_steps}")
        self.max_steps = max_steps
        self.active = False
        self._clear()

    def _clear(self) -> None:
        self._obs: dict[str, dict[int, object]] = {s: {} for s in STREAMS}
        self._actions: dict[int, np.ndarray] = {}
        self.dropped = 0

    def start(self) -> None:
        """Begin a new recording (discarding anything buffered)."""
        self._clear()
        self.active = True

    def put_obs(self, stream: str, stamp_ns: int, value) -> None:
        """Buffer one sample: an (H, W, 3) image, or (joint_pos, gripper) for joint_states."""
        if not self.active:
            return
        buf = self._obs[stream]
        if len(buf) >= self.max_steps and stamp_ns not in buf:
            self.dropped += 1
            return
        buf[int(stamp_ns)] = value

    def put_action(self, stamp_ns: int, action: np.ndarray) -> None:
        """Buffer one (7,) action; a re-sent action for the same stamp replaces the first."""
        if not self.active:
            return
        if len(self._actions) >= self.max_steps and stamp_ns not in self._actions:
            self.dropped += 1
            return
        self._actions[int(stamp_ns)] = np.asarray(action, np.float64)

    @property
    def n_actions(self) -> int:
        return len(self._actions)

    def stop(self, info: EpisodeInfo | None = None) -> Episode:
        """End the recording and return the paired demonstration.

        Raises:
            ValueError: nothing could be paired (no actions, or no observation before any action),
                naming which stream was empty.
        """
        self.active = False
        try:
            return self._pair(info or EpisodeInfo(success=True))
        finally:
            self._clear()

    def _pair(self, info: EpisodeInfo) -> Episode:
        if not self._actions:
            raise ValueError("recording has no messages on the action topic")
        empty = [s for s in STREAMS if not self._obs[s]]
        if empty:
            raise ValueError("recording has no messages on " + ", ".join(empty))
        stamps = {s: sorted(self._obs[s]) for s in STREAMS}
        rows = []  # (stamp, agentview, wrist, (joint_pos, gripper), action)
        for t in sorted(self._actions):
            picked = []
            for s in STREAMS:
                i = bisect.bisect_right(stamps[s], t) - 1  # latest sample stamped <= t
                if i < 0:
                    break
                picked.append(self._obs[s][stamps[s][i]])
            if len(picked) == len(STREAMS):
                rows.append((t, *picked, self._actions[t]))
        if not rows:
            raise ValueError("recording has no action stamped at or after an observation of every stream")
        shapes = {r[1].shape for r in rows} | {r[2].shape for r in rows}
        if len(shapes) != 1:
            raise ValueError(f"recorded images changed size during the recording: {sorted(shapes)}")
        ep = Episode(
            agentview=np.stack([r[1] for r in rows]),  # (T, H, W, 3)
            wrist=np.stack([r[2] for r in rows]),
            joint_pos=np.stack([r[3][0] for r in rows]).astype(np.float64),  # (T, 7)
            gripper=np.stack([r[3][1] for r in rows]).astype(np.float64),  # (T, 2)
            actions=np.stack([r[4] for r in rows]),  # (T, 7)
            stamps_ns=np.array([r[0] for r in rows], dtype=np.int64),
            info=info,
        )
        return ep.validate("live recording")
