"""Close a hinged door (LIBERO's microwave) by pushing it round its hinge."""
from __future__ import annotations

import mujoco
import numpy as np

from robossm_ros.sim.experts import geometry as G
from robossm_ros.sim.experts.base import (GRIPPER_CLOSE, R_DOWN, Phase, PhaseExpert, rise_to,
                                          top_down_along)
from robossm_ros.sim.experts.scene import TIP_BELOW_SITE


class DoorCloseExpert(PhaseExpert):
    """Close a hinged door (the microwave) by pushing its face around the hinge.

    Top-down, closed fingers, the palm lying along the door; the push point sits at about half
    the door's width (clear of the handle at its free end) on the side the door closes towards,
    and is recomputed every step, so the hand follows the door's arc until it is shut.

    Args:
        obj: the articulated object (``"microwave_1"``).
    """

    def __init__(self, env, rng: np.random.Generator, obj: str, max_attempts: int = 2):
        super().__init__(env, rng)
        raw = env.raw
        model = env.sim.model._model
        art = raw.get_object(obj)
        self.joint = art.joints[-1] if art.joints else None
        self.jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, self.joint)
        if self.jid < 0 or model.jnt_type[self.jid] != mujoco.mjtJoint.mjJNT_HINGE:
            raise KeyError(f"{env.task_name}: {obj!r} has no hinge joint")
        self.qadr = model.jnt_qposadr[self.jid]
        self.body = model.jnt_bodyid[self.jid]
        self.close_above = min(art.object_properties["articulation"]["default_close_ranges"])
        self.geoms = [g for b in G.body_subtree(model, self.body)
                      for g in G.collision_geoms(model, [b])]
        self.max_attempts, self.attempts = max_attempts, 0
        self.speed = float(rng.uniform(0.6, 1.0))
        self.frac = float(rng.uniform(0.5, 0.62))

    @property
    def q(self) -> float:
        return float(self.env.sim.data.qpos[self.qadr])

    def geometry(self):
        """(hinge xy, radial unit u, closing tangent t, door radius, half thickness, top z)."""
        model, data = self.env.sim.model._model, self.env.sim.data._data
        b = self.body
        hinge = data.xpos[b] + data.xmat[b].reshape(3, 3) @ model.jnt_pos[self.jid]
        axis = data.xmat[b].reshape(3, 3) @ model.jnt_axis[self.jid]
        pts = np.concatenate([G.geom_points(model, data, g) for g in self.geoms])
        rel = pts[:, :2] - hinge[:2]
        far = pts[np.argmax(np.linalg.norm(rel, axis=1))]
        u = (far[:2] - hinge[:2]) / np.linalg.norm(far[:2] - hinge[:2])
        t = np.cross(axis, [u[0], u[1], 0.0])[:2]  # motion of the door as q increases (closing)
        t /= np.linalg.norm(t)
        radius = float(np.linalg.norm(far[:2] - hinge[:2]))
        thick = float(np.percentile(np.abs(rel @ t), 90))
        return hinge, u, t, radius, thick, float(pts[:, 2].max()), float(pts[:, 2].min())

    def plan(self, priv: dict) -> list[Phase]:
        if self.attempts >= self.max_attempts or self.q > self.close_above:
            return []
        self.attempts += 1
        s = self.speed
        hinge, u, t, radius, thick, top, bottom = self.geometry()
        z_push = bottom + 0.45 * (top - bottom) + TIP_BELOW_SITE

        def point(p, back: float, up: float = 0.0):
            h, u_, t_, r_, th, _, _ = self.geometry()
            xy = h[:2] + u_ * r_ * self.frac - t_ * (th + back)
            rot = top_down_along(np.array([u_[0], u_[1], 0.0]), R_DOWN)
            return np.array([xy[0], xy[1], z_push + up]), rot

        return [
            Phase("rise", rise_to(max(priv["eef_pos"][2], top + 0.08), R_DOWN), GRIPPER_CLOSE,
                  tol=0.03, speed=s, max_steps=40),
            Phase("above", lambda p: point(p, 0.06, top + 0.06 - z_push), GRIPPER_CLOSE,
                  tol=0.015, speed=s, max_steps=140),
            Phase("down", lambda p: point(p, 0.06), GRIPPER_CLOSE, tol=0.01, speed=0.5 * s + 0.2,
                  max_steps=60),
            *self.pause(0, 3, GRIPPER_CLOSE),
            # aim a few cm past the door face: the hand pushes and follows the arc
            Phase("push", lambda p: point(p, -0.05), GRIPPER_CLOSE, speed=0.4 * s + 0.2,
                  max_steps=220, until=lambda p: self.q > self.close_above + 0.001),
            Phase("back", lambda p: point(p, 0.06, 0.05), GRIPPER_CLOSE, tol=0.02, speed=s,
                  max_steps=30),
        ]
