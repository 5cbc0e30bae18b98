"""Shapes of things in a LIBERO scene, read from the MuJoCo model (privileged, for the experts).

Object sizes are not in LIBERO's metadata, so the experts measure them: the world-frame points
of an object's collision geoms (mesh vertices, box corners, cylinder rims) give its extents,
grasp height and the narrow side to close the fingers across.
"""
from __future__ import annotations

import mujoco
import numpy as np

_BOX_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)


def body_subtree(model, root: int) -> list[int]:
    """Ids of ``root`` and every body below it."""
    ids = [root]
    for b in range(model.nbody):
        p = b
        while p not in (0, root) and model.body_parentid[p] != p:
            p = model.body_parentid[p]
            if p == root:
                ids.append(b)
                break
    return sorted(set(ids))


def collision_geoms(model, bodies: list[int]) -> list[int]:
    """Geoms of ``bodies`` that take part in contacts (visual-only geoms excluded)."""
    body_set = set(bodies)
    return [g for g in range(model.ngeom) if model.geom_bodyid[g] in body_set
            and (model.geom_contype[g] or model.geom_conaffinity[g])]


def geom_points(model, data, geom: int) -> np.ndarray:
    """(N, 3) world-frame points bounding one geom."""
    pos, mat = data.geom_xpos[geom], data.geom_xmat[geom].reshape(3, 3)
    size = model.geom_size[geom]
    gtype = model.geom_type[geom]
    if gtype == mujoco.mjtGeom.mjGEOM_MESH:
        mid = model.geom_dataid[geom]
        adr, num = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
        local = model.mesh_vert[adr:adr + num]
    elif gtype == mujoco.mjtGeom.mjGEOM_BOX:
        local = _BOX_CORNERS * size
    elif gtype in (mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_CAPSULE):
        ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
        ring = np.stack([np.cos(ang) * size[0], np.sin(ang) * size[0]], 1)
        half = size[1] + (size[0] if gtype == mujoco.mjtGeom.mjGEOM_CAPSULE else 0.0)
        local = np.concatenate([np.c_[ring, np.full(16, -half)], np.c_[ring, np.full(16, half)]])
    elif gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
        local = _BOX_CORNERS * size[0]
    elif gtype == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        local = _BOX_CORNERS * size
    else:  # planes, height fields: not part of graspable objects
        return np.zeros((0, 3))
    return pos + local @ mat.T


def body_points(sim, body_name: str) -> np.ndarray:
    """(N, 3) world-frame collision points of a body and its children."""
    model, data = sim.model._model, sim.data._data
    root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body_name)
    if root < 0:
        raise KeyError(f"no body named {body_name!r} in the scene")
    pts = [geom_points(model, data, g) for g in collision_geoms(model, body_subtree(model, root))]
    pts = [p for p in pts if len(p)]
    return np.concatenate(pts) if pts else np.zeros((0, 3))


def narrow_axis(points: np.ndarray, step_deg: float = 3.0) -> tuple[float, float, float]:
    """The horizontal direction across which an object is narrowest.

    Args:
        points: (N, 3) world points of the object.

    Returns:
        (angle in rad of the narrow direction in [-pi/2, pi/2), width along it, length across it).
    """
    xy = points[:, :2] - points[:, :2].mean(0)
    best = (0.0, np.inf, 0.0)
    for deg in np.arange(-90.0, 90.0, step_deg):
        a = np.deg2rad(deg)
        d = np.array([np.cos(a), np.sin(a)])
        w = np.ptp(xy @ d)
        if w < best[1] - 1e-6:
            n = np.array([-d[1], d[0]])
            best = (a, float(w), float(np.ptp(xy @ n)))
    return best


def center_xy(points: np.ndarray) -> np.ndarray:
    """Centre of the xy bounding box of ``points`` (better than the body origin for meshes)."""
    return (points[:, :2].min(0) + points[:, :2].max(0)) / 2
