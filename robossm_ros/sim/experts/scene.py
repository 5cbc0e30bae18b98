"""What the experts know about a scene: the hand's shape, object extents, obstacles, regions.

Everything is read from the MuJoCo model at planning time (privileged state); nothing here moves
the robot.
"""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from robossm_ros.sim.experts import geometry as G
from robossm_ros.sim.experts.base import closing_axis

# Panda hand, measured from its collision geoms in the grip-site frame (tests/sim check it):
# the open fingers reach 9 mm below the grip site and span 6.6 cm either side of it along the
# closing axis (1 cm deep); the hand body above them is 21 cm long along the closing axis,
# 6.4 cm deep, and starts 3.1 cm above the grip site.
TIP_BELOW_SITE = 0.009
FINGER_HALF_SPAN, FINGER_HALF_DEPTH = 0.066, 0.010
PALM_ABOVE_SITE, PALM_HALF_SPAN, PALM_HALF_DEPTH = 0.031, 0.105, 0.032
MAX_OPENING = 0.072  # widest span the open fingers take with some play (m)


@dataclass
class ObjectShape:
    """Extents of an object at planning time (world frame)."""

    bottom: float
    top: float
    center: np.ndarray  # (2,) xy centre of the bounding box
    body_offset: np.ndarray  # (3,) (centre x, centre y, bottom) minus the body origin
    narrow_angle: float  # direction (rad) across which it is narrowest
    width: float
    length: float
    mat0: np.ndarray  # (3, 3) body rotation when measured (the offsets are in that frame)

    @property
    def height(self) -> float:
        return self.top - self.bottom


def object_shape(env, name: str) -> ObjectShape:
    raw = env.raw
    pts = G.body_points(env.sim, raw.get_object(name).root_body)
    origin = env.sim.data.body_xpos[raw.obj_body_id[name]]
    angle, width, length = G.narrow_axis(pts)
    c = G.center_xy(pts)
    bottom = float(pts[:, 2].min())
    mat0 = env.sim.data.body_xmat[raw.obj_body_id[name]].reshape(3, 3).copy()
    return ObjectShape(bottom, float(pts[:, 2].max()), c,
                       np.array([c[0] - origin[0], c[1] - origin[1], bottom - origin[2]]),
                       angle, width, length, mat0)


def live_center_bottom(env, name: str, shape: ObjectShape) -> tuple[np.ndarray, float]:
    """Current (xy centre, bottom z) of an object, from its body pose (it may have moved)."""
    raw = env.raw
    bid = raw.obj_body_id[name]
    pos = env.sim.data.body_xpos[bid]
    mat = env.sim.data.body_xmat[bid].reshape(3, 3)
    # the offset was measured in the world frame at planning time: rotate it with the body
    off = mat @ (shape.mat0.T @ shape.body_offset)
    return pos[:2] + off[:2], float(pos[2] + off[2])


def obstacle_points(env, exclude: set[str]) -> np.ndarray:
    """Collision points of every object and fixture except ``exclude`` (and the floor/table)."""
    raw = env.raw
    pts = []
    for name in list(raw.objects_dict) + list(raw.fixtures_dict):
        if name in exclude:
            continue
        body = raw.get_object(name).root_body
        p = G.body_points(env.sim, body)
        if len(p) and name in raw.fixtures_dict and np.ptp(p[:, 0]) > 0.6:
            continue  # the table / floor itself
        pts.append(p)
    return np.concatenate(pts) if pts else np.zeros((0, 3))


def hand_collisions(points: np.ndarray, xy: np.ndarray, z_site: float, yaw: float,
                    margin: float = 0.01) -> float:
    """How badly a top-down hand at (xy, z_site, yaw) would hit ``points`` coming from above.

    Returns:
        0.0 when clear, otherwise the summed penetration depth (m) of the offending points.
    """
    if not len(points):
        return 0.0
    u_axis = closing_axis(yaw)[:2]
    v_axis = np.array([-u_axis[1], u_axis[0]])
    d = points[:, :2] - xy
    u, v, z = d @ u_axis, d @ v_axis, points[:, 2]
    pen = 0.0
    for half_u, half_v, z_from in ((FINGER_HALF_SPAN, FINGER_HALF_DEPTH, z_site - TIP_BELOW_SITE),
                                   (PALM_HALF_SPAN, PALM_HALF_DEPTH, z_site + PALM_ABOVE_SITE)):
        inside = (np.abs(u) < half_u + margin) & (np.abs(v) < half_v + margin) & (z > z_from)
        if inside.any():
            pen += float(np.sum(np.minimum(half_u + margin - np.abs(u[inside]),
                                           half_v + margin - np.abs(v[inside]))))
    return pen


def path_top(points: np.ndarray, xy0: np.ndarray, xy1: np.ndarray, radius: float = 0.11,
             default: float = 0.0) -> float:
    """Highest obstacle point within ``radius`` of the straight xy path ``xy0 -> xy1``."""
    if not len(points):
        return default
    d = xy1 - xy0
    L2 = float(d @ d)
    rel = points[:, :2] - xy0
    t = np.clip(rel @ d / L2, 0.0, 1.0) if L2 > 1e-12 else np.zeros(len(points))
    dist = np.linalg.norm(rel - t[:, None] * d, axis=1)
    near = points[dist < radius]
    return float(near[:, 2].max()) if len(near) else default


def region_box(env, site: str) -> tuple[np.ndarray, np.ndarray]:
    """(centre (3,), half extents (3,)) of a region site as LIBERO's ``in_box`` checks it."""
    raw = env.raw
    sid = env.sim.model.site_name2id(site)
    pos = env.sim.data.site_xpos[sid].copy()
    mat = env.sim.data.site_xmat[sid].reshape(3, 3)
    size = np.asarray(raw.object_sites_dict[site].size, float)
    return pos, np.abs(mat @ size)


def container_floor(env, container: str | None, center: np.ndarray, half: np.ndarray) -> float:
    """Height of the surface under a region: the top of the container's flat geoms below it."""
    if container is None:
        return float(center[2] - half[2])
    model, data = env.sim.model._model, env.sim.data._data
    root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY,
                             env.raw.get_object(container).root_body)
    best = None
    for g in G.collision_geoms(model, G.body_subtree(model, root)):
        p = G.geom_points(model, data, g)
        if not len(p) or np.ptp(p[:, 2]) > 0.03:
            continue
        lo, hi = p[:, :2].min(0), p[:, :2].max(0)
        if np.all(lo <= center[:2] + 0.02) and np.all(hi >= center[:2] - 0.02):
            top = float(p[:, 2].max())
            if top < center[2] + half[2] and (best is None or top > best):
                best = top
    return best if best is not None else float(center[2] - half[2])


def site_parent(env, site: str) -> str | None:
    """The object or fixture a region site belongs to (basket_1_contain_region -> basket_1)."""
    raw = env.raw
    for name in sorted(list(raw.objects_dict) + list(raw.fixtures_dict), key=len, reverse=True):
        if site.startswith(name + "_"):
            return name
    return None


def compartment_interior(env, container: str | None, center: np.ndarray, half: np.ndarray,
                         floor: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Free interior (xy centre, xy half extents) between the container walls around a region.

    Walls are the container's collision boxes rising above the floor, thin along one world
    axis and overlapping the region along the other; the nearest wall on each side bounds the
    interior. None when a side has no wall (an open tray, a plate).
    """
    if container is None:
        return None
    model, data = env.sim.model._model, env.sim.data._data
    root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY,
                             env.raw.get_object(container).root_body)
    lo, hi = center[:2] - half[:2], center[:2] + half[:2]
    bounds = [[lo[0] - 0.03, hi[0] + 0.03], [lo[1] - 0.03, hi[1] + 0.03]]
    found = [[False, False], [False, False]]
    for g in G.collision_geoms(model, G.body_subtree(model, root)):
        p = G.geom_points(model, data, g)
        if not len(p) or p[:, 2].max() < floor + 0.02:
            continue
        gmin, gmax = p[:, :2].min(0), p[:, :2].max(0)
        for ax in (0, 1):
            other = 1 - ax
            thin = gmax[ax] - gmin[ax] < 0.03
            overlaps = gmin[other] < center[other] + 0.5 * half[other] and \
                gmax[other] > center[other] - 0.5 * half[other]
            if not (thin and overlaps):
                continue
            if gmax[ax] <= center[ax] and gmax[ax] > bounds[ax][0]:
                bounds[ax][0], found[ax][0] = float(gmax[ax]), True
            elif gmin[ax] >= center[ax] and gmin[ax] < bounds[ax][1]:
                bounds[ax][1], found[ax][1] = float(gmin[ax]), True
    if not all(all(f) for f in found):
        return None
    b = np.array(bounds)
    return b.mean(1), (b[:, 1] - b[:, 0]) / 2
