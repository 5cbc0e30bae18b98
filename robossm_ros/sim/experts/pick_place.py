"""Pick an object and place it in a container region (basket, tray, caddy compartment, drawer)
or on a target (plate, table region).

The script: rise to a transit height, hover above the object with the fingers turned across its
narrow side, descend, close, lift until the object clears everything on the way, carry it over
the target region, lower it until its bottom is just above the container floor, open, retreat.
A grasp that did not take (the object did not rise with the hand) is retried with a new offset.
"""
from __future__ import annotations

import numpy as np

from robossm_ros.sim.experts.base import (GRIPPER_CLOSE, GRIPPER_OPEN, OSC_POS_SCALE, Phase,
                                          PhaseExpert, hand_rotation, offset_from_start, rise_to,
                                          rotvec, yaw_for_closing)
from robossm_ros.sim.experts.scene import (MAX_OPENING, PALM_ABOVE_SITE, TIP_BELOW_SITE,
                                           ObjectShape, compartment_interior,
                                           container_floor, hand_collisions,
                                           live_center_bottom, object_shape, obstacle_points,
                                           path_top, region_box, site_parent)

GRASP_Z_TOL = 0.006
"""How close to grip height (m) the hand must be to close."""
GRASP_XY_TOL = 0.012
"""How far off the chosen grasp point sideways (m) the hand may be when it closes."""
CLOSE_WAIT = 40
"""Steps the close phase waits for the fingers to shut before giving the grasp up (the expert's own close
shuts them within its first 10-13 steps; a policy that drives may not close at all)."""
FINGERS_OPEN_GAP = 0.08
"""Gap (m, left minus right finger target) of the fully open Panda gripper."""


class PickPlace(PhaseExpert):
    """Pick ``obj`` and put it in region site ``target`` (or on object ``target``).

    Args:
        env, rng: see :class:`~robossm_ros.sim.experts.base.Expert`.
        obj: the object to move; default the first object of the task's goal.
        target: a region site (``In``) or an object (``On``); default from the goal.
        max_attempts: grasp attempts before giving up.
    """

    def __init__(self, env, rng: np.random.Generator, obj: str | None = None,
                 target: str | None = None, max_attempts: int = 3, grasp_top: bool | None = None):
        super().__init__(env, rng)
        if obj is None or target is None:
            pred = next(p for p in env.goal_predicates() if p[0] in ("in", "on"))
            obj, target = pred[1], pred[2]
        self.obj, self.target = obj, target
        # a book stands in a caddy compartment: hold it near its top so the fingers stay above
        # the compartment walls while it is lowered in
        self.grasp_top = ("book" in obj) if grasp_top is None else grasp_top
        self.max_attempts = max_attempts
        self.attempts = 0
        self.shape: ObjectShape | None = None
        self.speed = float(rng.uniform(0.55, 1.0))
        self._approach: list[Phase] = []  # the current plan's phases before its close
        self._after_grasp: list[Phase] = []  # its phases after the close: lift, carry, ..., retreat
        self._handed = False  # the current plan found its grasp made for it (see act)

    # ------------------------------------------------------------------ geometry
    def _target_geometry(self):
        env = self.env
        if self.target in env.raw.object_sites_dict:
            center, half = region_box(env, self.target)
            parent = site_parent(env, self.target)
            floor = container_floor(env, parent, center, half)
        else:  # On an object (plate): its top, its centre
            shape = object_shape(env, self.target)
            center = np.array([*shape.center, shape.top])
            half = np.array([0.02, 0.02, 0.0])
            parent, floor = self.target, shape.top
        return center, half, parent, floor

    def _choose_grasp(self, obstacles: np.ndarray) -> tuple[float, np.ndarray, float]:
        """Pick (hand yaw, grasp xy, grip-site height) that keeps the hand clear of neighbours.

        Candidates: closing directions within the angle at which the object still fits between
        the open fingers, grasp points shifted along the object's long side (a box may be held
        near one end when a tall neighbour stands beside its middle), a few heights. The least
        colliding candidate wins; ties go to the most central, least turned grasp.
        """
        s, rng = self.shape, self.rng
        if s.width > MAX_OPENING:
            return self._choose_rim_grasp(obstacles)
        round_ = s.length - s.width < 0.008
        z_lo = s.bottom + max(TIP_BELOW_SITE + 0.004, min(0.55 * s.height, s.height - 0.02))
        # the hand body starts PALM_ABOVE_SITE above the grip site: on a tall object, grip high
        # enough that its top stays below the palm (else the palm lands on it and tips it over)
        z_lo = max(z_lo, s.top - PALM_ABOVE_SITE + 0.008)
        z_hi = max(z_lo, s.top - 0.015)
        if self.grasp_top:
            z_lo = z_hi = s.top - float(rng.uniform(0.02, 0.026))
        long_axis = np.array([-np.sin(s.narrow_angle), np.cos(s.narrow_angle)])
        # (closing direction, its extent, the other extent, shift axis, extra cost)
        options = [(s.narrow_angle, s.width, s.length, long_axis, 0.0)]
        if not round_ and s.length <= MAX_OPENING - 0.005:
            # a small box also fits the long way: a fallback when neighbours crowd the other
            options.append((s.narrow_angle + np.pi / 2, s.length, s.width,
                            np.array([np.cos(s.narrow_angle), np.sin(s.narrow_angle)]), 0.4))
        candidates = []
        for angle, across, other, shift_axis, extra in options:
            base = yaw_for_closing(angle)
            if round_:
                devs, shifts = np.deg2rad(np.arange(-60, 61, 10.0)), np.array([0.0])
            else:
                # largest deviation phi with across*cos(phi) + other*sin(phi) <= MAX_OPENING
                phis = np.deg2rad(np.arange(0, 31, 1.0))
                fits = phis[across * np.cos(phis) + other * np.sin(phis) <= MAX_OPENING]
                phi_max = float(fits.max()) if len(fits) else 0.0
                devs = np.linspace(-phi_max, phi_max, 2 * int(np.rad2deg(phi_max) // 4) + 1)
                reach = max(0.5 * other - 0.015, 0.0)
                shifts = np.linspace(-reach, reach, 5) if reach > 0.004 else np.array([0.0])
            for dev in devs:
                for shift in shifts:
                    candidates.append((float((base + dev + np.pi / 2) % np.pi - np.pi / 2),
                                       s.center + shift * shift_axis,
                                       abs(dev) + 4.0 * abs(shift) + extra))
        best = None
        for z in np.linspace(z_lo, z_hi, 3):
            for yaw, xy, c in candidates:
                pen = hand_collisions(obstacles, xy, z, yaw)
                key = (pen > 1e-9, pen, c + 0.3 * abs(yaw) + 2.0 * (z - z_lo))
                if best is None or key < best[0]:
                    best = (key, yaw, xy, z)
            if best[0][1] == 0.0:
                break
        jitter = float(rng.uniform(-0.1, 0.1)) if round_ else 0.0
        self.grasp_info = {"yaw_deg": float(np.rad2deg(best[1])), "z": float(best[3]),
                           "shift": float(np.dot(best[2] - s.center, long_axis)),
                           "penetration": float(best[0][1]), "round": bool(round_)}
        return float(best[1] + jitter), best[2] - s.center, float(best[3])

    def _choose_rim_grasp(self, obstacles: np.ndarray) -> tuple[float, np.ndarray, float]:
        """A bowl is wider than the open fingers: pinch its wall, one finger inside, closing
        radially, at the rim point whose hand pose is least crowded."""
        s, rng = self.shape, self.rng
        radius = 0.5 * s.width - 0.006  # the middle of the wall
        z = s.top - float(rng.uniform(0.014, 0.02))
        best = None
        for deg in np.arange(0.0, 360.0, 20.0):
            a = np.deg2rad(deg)
            xy = s.center + radius * np.array([np.cos(a), np.sin(a)])
            yaw = yaw_for_closing(a)
            # the object's own far wall is not an obstacle for a rim grasp
            pen = hand_collisions(obstacles, xy, z, yaw)
            key = (pen > 1e-9, pen, 0.3 * abs(yaw))
            if best is None or key < best[0]:
                best = (key, yaw, xy)
        self.grasp_info = {"yaw_deg": float(np.rad2deg(best[1])), "z": z, "rim": True,
                           "penetration": float(best[0][1])}
        return float(best[1]), best[2] - s.center, z

    def _place_yaw(self, yaw: float, half: np.ndarray) -> float:
        """Hand yaw for setting the object down: turned so a long object lies along a narrow
        region's long side (a book into a caddy compartment); otherwise the grasp yaw."""
        s = self.shape
        short, long_ = sorted(half[:2])
        if long_ < 1.3 * short or s.length < 2 * short - 0.01:
            return yaw
        long_angle = 0.0 if half[0] >= half[1] else np.pi / 2
        wide = s.narrow_angle + np.pi / 2  # the object's long side (turns with the hand)
        delta = ((long_angle - wide) + np.pi / 2) % np.pi - np.pi / 2
        return float(((yaw + delta) + np.pi / 2) % np.pi - np.pi / 2)

    def _tight_placement(self, yaw, center, half, parent, floor
                         ) -> tuple[float, np.ndarray] | None:
        """(hand yaw, xy) for an object that nearly fills a walled compartment, else None.

        The object goes to the middle of the free space between the walls (the region box may
        sit a few mm off it), its long side along x or y, whichever leaves more play; the
        jitter stays within that play.
        """
        s, rng = self.shape, self.rng
        if s.length < 1.6 * min(half[:2]):
            return None
        interior = compartment_interior(self.env, parent, center, half, floor)
        if interior is None or np.any(np.abs(interior[1] - half[:2]) > 0.015):
            return None
        icenter, ihalf = interior
        wide = s.narrow_angle + np.pi / 2
        best = None
        for target in (0.0, np.pi / 2):  # square to the walls: a slanted book catches a rim
            delta = ((target - wide) + np.pi / 2) % np.pi - np.pi / 2
            a = wide + delta
            ext = np.array([s.length * abs(np.cos(a)) + s.width * abs(np.sin(a)),
                            s.length * abs(np.sin(a)) + s.width * abs(np.cos(a))])
            play = ihalf - 0.5 * ext
            key = float(play.min()) - 0.002 * abs(delta)
            if best is None or key > best[0]:
                best = (key, delta, play)
        _, delta, play = best
        yaw_place = float(((yaw + delta) + np.pi / 2) % np.pi - np.pi / 2)
        span = np.clip(play - 0.004, 0.0, 0.015)
        return yaw_place, icenter + rng.uniform(-1, 1, size=2) * span

    def _place_spot(self, center, half, floor, obstacles, aligned: bool = False
                    ) -> tuple[np.ndarray, float]:
        """Where in the region to set the object down, and the height of what it lands on.

        The region centre (jittered), or, when things already lie in the region (the second
        object of a LIBERO-Long task), the free spot farthest from them.
        """
        rng, shape = self.rng, self.shape
        if aligned:  # long side along the region's long axis: little play that way
            ext = (np.array([shape.width, shape.length]) if half[0] < half[1]
                   else np.array([shape.length, shape.width]))
            span = np.maximum(half[:2] - 0.5 * ext - 0.004, 0.0)
        else:
            span = np.maximum(half[:2] - 0.5 * shape.width - 0.005, 0.0)
        inside = obstacles[(np.abs(obstacles[:, 0] - center[0]) < half[0])
                           & (np.abs(obstacles[:, 1] - center[1]) < half[1])
                           & (obstacles[:, 2] > floor + 0.005)
                           & (obstacles[:, 2] < center[2] + half[2])
                           ] if len(obstacles) else obstacles
        if not len(inside):
            xy = center[:2] + rng.uniform(-1, 1, size=2) * np.minimum(span, 0.015)
            return xy, floor
        grid = [center[:2] + np.array([u, v]) * span for u in np.linspace(-1, 1, 7)
                for v in np.linspace(-1, 1, 7)]
        dist = [np.min(np.linalg.norm(inside[:, :2] - g, axis=1)) for g in grid]
        xy = grid[int(np.argmax(dist))] + rng.uniform(-0.005, 0.005, size=2)
        near = inside[np.linalg.norm(inside[:, :2] - xy, axis=1) < 0.5 * shape.length + 0.01]
        return xy, float(max(floor, near[:, 2].max())) if len(near) else floor

    def placed(self) -> bool:
        """The goal predicate for this object holds (LIBERO's own check)."""
        kind = "in" if self.target in self.env.raw.object_sites_dict else "on"
        return bool(self.env.raw._eval_predicate([kind, self.obj, self.target]))

    # ------------------------------------------------------------------ plan
    def plan(self, priv: dict) -> list[Phase]:
        if self.attempts >= self.max_attempts or (self.attempts and self.placed()):
            return []
        self.attempts += 1
        self._handed = False
        env, rng = self.env, self.rng
        self.shape = object_shape(env, self.obj)
        shape = self.shape
        obstacles = obstacle_points(env, {self.obj})
        center, half, parent, floor = self._target_geometry()
        yaw, grasp_off, z_grasp = self._choose_grasp(obstacles)
        rot_grasp = hand_rotation(yaw)
        tight = self._tight_placement(yaw, center, half, parent, floor)
        lower_speed = 0.5 * self.speed + 0.1
        align_tol, sink = 0.005, None
        if tight is not None:  # nearly fills a compartment (a book in the caddy): go gently
            yaw_place, place_xy = tight
            # ~7 mm of play: the target sinks a fixed step below the hand each control step, so
            # the sideways correction is not starved by the speed cap (aiming far below, the
            # hand drifted ~6 mm on the way down and the book's edge landed on a wall top)
            lower_speed, align_tol, sink = 0.6, 0.003, 0.25 * OSC_POS_SCALE
        else:
            yaw_place = self._place_yaw(yaw, half)
            place_xy, floor = self._place_spot(center, half, floor, obstacles,
                                               aligned=yaw_place != yaw)
        rot_place = hand_rotation(yaw_place)
        grip_below = z_grasp - shape.bottom  # grip site height above the object's bottom
        # clear the tallest thing in the scene (and the container rim) with the held object
        tops = obstacles[:, 2].max() if len(obstacles) else floor
        z_carry = float(min(tops + 0.035 + grip_below + rng.uniform(0.0, 0.02),
                            priv["eef_pos"][2] + 0.35))
        z_above = max(shape.top + 0.06, z_grasp + 0.10) + float(rng.uniform(0.0, 0.03))
        z_above = min(z_above, z_carry)
        off = rng.uniform(-0.012, 0.012, size=2)
        drop = float(rng.uniform(0.01, 0.025))
        s = self.speed

        def obj_now():
            return live_center_bottom(env, self.obj, shape)

        def above(p):
            c, _ = obj_now()
            xy = c + grasp_off + off
            return np.array([xy[0], xy[1], z_above]), rot_grasp

        def down(p):
            c, _ = obj_now()
            return np.array([c[0] + grasp_off[0], c[1] + grasp_off[1], z_grasp]), rot_grasp

        def at_grasp(p):
            # close once at grip height, however exactly the hand is centred sideways (within
            # GRASP_XY_TOL: the open fingers straddle the object anyway, and a hand that has got
            # down to grip height cannot be off across the closing direction by more than the play
            # between fingers and object). A closing decision that needs millimetre centring is one
            # a policy that sees the object to ~1 cm can never take.
            pos, rot = down(p)
            e = pos - p["eef_pos"]
            return (abs(e[2]) < GRASP_Z_TOL and np.linalg.norm(e[:2]) < GRASP_XY_TOL
                    and np.linalg.norm(rotvec(rot @ p["eef_mat"].T)) < 0.08)

        def lift(p):
            return np.array([p["eef_pos"][0], p["eef_pos"][1], z_carry]), rot_grasp

        def carry(p):
            c, _ = obj_now()
            e = p["eef_pos"]
            return (np.array([place_xy[0] + e[0] - c[0], place_xy[1] + e[1] - c[1], z_carry]),
                    rot_place)

        def lower(p):
            c, _ = obj_now()
            e = p["eef_pos"]
            # aim below the release height so the hand keeps moving until low_enough() fires
            z = floor + drop + grip_below - 0.05
            if sink is not None:
                z = max(z, e[2] - sink)
            return np.array([place_xy[0] + e[0] - c[0], place_xy[1] + e[1] - c[1], z]), rot_place

        history: list[float] = []

        def low_enough(p):
            bottom = obj_now()[1]
            history.append(bottom)
            # stop at the release height, or when the object rests on something (not sinking)
            stalled = len(history) > 8 and history[-5] - bottom < 0.002
            return bottom < floor + drop or stalled

        # fingertips above everything: safe to move sideways (never drag a basket along)
        z_clear = float(tops + TIP_BELOW_SITE + 0.03)
        # on the way to the object, the hand only has to clear what lies along its path
        start_xy = priv["eef_pos"][:2]
        z_transit = max(z_above, path_top(obstacles, start_xy, shape.center, default=floor)
                        + TIP_BELOW_SITE + 0.025)
        phases = []
        if priv["eef_pos"][2] < z_transit - 0.02:
            phases.append(Phase("rise", rise_to(z_transit, rot_grasp), GRIPPER_OPEN,
                                tol=0.02, speed=s, max_steps=60))
        if z_transit > z_above + 0.02:
            phases.append(Phase("transit", lambda p: (above(p)[0] + [0, 0, z_transit - z_above],
                                                      rot_grasp),
                                GRIPPER_OPEN, tol=0.02, speed=s, max_steps=120))
        phases += [
            Phase("above", above, GRIPPER_OPEN, tol=0.012, speed=s, max_steps=120),
            *self.pause(0, 3),
            Phase("descend", down, GRIPPER_OPEN, speed=0.5 * s + 0.15, max_steps=80, until=at_grasp),
            # the fingers shut within the first few of these steps when the expert drives; when a policy
            # drives (robossm dagger) and does not close, the label stays "close here" a while longer
            Phase("close", None, GRIPPER_CLOSE, min_steps=int(rng.integers(10, 14)), max_steps=CLOSE_WAIT,
                  until=lambda p: self.fingers_shut()),
            Phase("lift", lift, GRIPPER_CLOSE, tol=0.02, speed=s, max_steps=80),
            Phase("carry", carry, GRIPPER_CLOSE, tol=0.012, speed=s, max_steps=150),
            *self.pause(0, 3, GRIPPER_CLOSE),
            # settle the swing: the object centred over its spot before going down
            Phase("align", carry, GRIPPER_CLOSE, speed=0.4, max_steps=40,
                  until=lambda p: np.linalg.norm(obj_now()[0] - place_xy) < align_tol),
            Phase("lower", lower, GRIPPER_CLOSE, tol=0.005, speed=lower_speed, max_steps=80,
                  until=low_enough),
            Phase("release", None, GRIPPER_OPEN, min_steps=int(rng.integers(6, 10)), max_steps=10,
                  until=lambda p: True),
            Phase("retreat", rise_to(max(z_clear, floor + grip_below + 0.08)),
                  GRIPPER_OPEN, tol=0.02, speed=s, max_steps=50),
        ]
        close = next(i for i, ph in enumerate(phases) if ph.name == "close")
        self._approach = phases[:close]
        self._after_grasp = phases[close + 1:]
        return phases

    def act(self, obs: dict) -> np.ndarray:
        # a grasp someone else made (a policy driving, robossm dagger) while this script still approaches:
        # go on from the lift, never "open" over an object already in the hand
        a = super().act(obs)
        if any(self.current is ph for ph in self._approach) and self.in_hand(obs["privileged"]):
            self.current, self.queue, self._handed = None, list(self._after_grasp), True
            a = super().act(obs)  # this step's action from the lift on
        return a

    def in_hand(self, priv: dict) -> bool:
        """The fingers are shut on this object: closing commanded, the fingers stopped apart, and the object
        between them (its centre within 3 cm sideways of the grip site, the site within its height)."""
        if self.shape is None or not self.fingers_shut():
            return False
        robot = self.env.raw.robots[0]
        fingers = self.env.sim.data.qpos[robot._ref_gripper_joint_pos_indexes]
        center, bottom = live_center_bottom(self.env, self.obj, self.shape)
        eef = priv["eef_pos"]
        return bool(fingers[0] - fingers[1] > 0.004 and np.linalg.norm(eef[:2] - center) < 0.03
                    and bottom < eef[2] < bottom + self.shape.height + 0.01)

    def fingers_shut(self) -> bool:
        """The executed gripper commands have shut the fingers at least half way: their actuators' target
        gap (robosuite moves it 1 cm per closing step; the expert's own close gets there in 4 steps),
        whatever the fingers met on the way."""
        robot = self.env.raw.robots[0]
        target = self.env.sim.data.ctrl[robot._ref_joint_gripper_actuator_indexes]
        return float(target[0] - target[1]) < 0.5 * FINGERS_OPEN_GAP

    def held(self) -> bool:
        """The object rose with the hand and the fingers are not shut on nothing (for a grasp this script
        found already made, :meth:`in_hand`: it was planned with the object up)."""
        if self._handed:
            return self.in_hand(self.env.privileged())
        _, bottom = live_center_bottom(self.env, self.obj, self.shape)
        fingers = self.env.sim.data.qpos[self.env.raw.robots[0]._ref_gripper_joint_pos_indexes]
        return bottom > self.shape.bottom + 0.02 and abs(fingers[0] - fingers[1]) > 0.003

    def on_phase_end(self, phase: Phase, priv: dict) -> None:
        if phase.name == "close" and not self.fingers_shut():
            # a policy at the grasp pose that never closed (robossm dagger): back off and approach again
            self.queue = [Phase("backoff", offset_from_start([0, 0, 0.06]), GRIPPER_OPEN, tol=0.015, max_steps=25)]
        elif phase.name in ("lift", "carry") and not self.held():
            # missed or dropped: open, back off upwards, plan again from the current state
            self.queue = [Phase("reopen", None, GRIPPER_OPEN, min_steps=6, max_steps=6,
                                until=lambda p: True),
                          Phase("backoff", offset_from_start([0, 0, 0.06]), GRIPPER_OPEN,
                                tol=0.015, max_steps=25)]
