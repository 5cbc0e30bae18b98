"""How much geometry the cameras draw: LIBERO's visual meshes as shipped, or reduced to what they show.

A camera step in LIBERO costs ~10x its physics, and on a software rasteriser (llvmpipe) that cost is
the triangle count: a LIBERO-Object scene draws ~300k faces twice per step (two cameras), the scanned
groceries 14-29k each, the Panda's links 12-15k, for 64-128 px images where an object is a few dozen
pixels. ``render_detail`` picks what the cameras draw:

- ``full``: every mesh as shipped;
- ``fast``: each visual mesh simplified once to a geometric error of at most :data:`MAX_ERROR_M`
  (0.4 mm, below a pixel of the wrist camera at grasp distance), texture seams kept; a smooth-shaded
  mesh that this cannot halve because its normal seams pin its vertices (the woven basket: 71k corners
  on 33k positions) is simplified again with those seams welded, to at most :data:`WELDED_MAX_ERROR_M`
  (0.2 mm), each new corner taking the stored normal at its position nearest its face's.

What ``fast`` touches, and what it leaves alone:

- only meshes every geom of which is visual (``contype == conaffinity == 0``): collision meshes and
  the compiled model's physics (masses, inertias, contacts) are untouched, so a trajectory is the
  same bit for bit under either setting (``tests/sim/test_render_detail.py``);
- not the meshes on the bodies that carry a rendered camera (the gripper seen by the wrist camera at
  a few cm, always in view) and not a mesh neither pass reduces enough (:data:`MIN_SAVING`,
  :data:`WELDED_MIN_SAVING`); the second pass's error is small because the basket's strands are
  thinner than a pixel: each collapse flips which strand or hole a pixel shows (0.2 mm adds ~0.4
  levels to a basket scene's mean difference, 0.4 mm ~0.9; ``robossm bench sim``);
- the reduction is written into the compiled model's render arrays of those meshes (faces, their
  normal and texture-coordinate indices, normals) and uploaded to the offscreen GL context; no
  new vertex is made (the simplifier keeps a subset of the original vertices, each with its own
  texture coordinate), so textures stay where they were;
- and each camera is sent only the geoms whose bounding sphere meets its view frustum (MuJoCo sends
  every geom to every camera; the wrist camera sees a few of them). That part changes no pixel.

How the pixels are made is set too (:func:`configure_rasterizer`, for both settings): Mesa's software
rasteriser (llvmpipe) splits a frame into 64x64 tiles and hands them to worker threads, one per core by
default. A 64-128 px camera is one to four tiles, so the threads only add hand-offs, and with two demo
or evaluation workers on two cores they compete with the other process: rasterising in the calling
thread (``LP_NUM_THREADS=0``) gives the same pixels, bit for bit (``tests/sim/test_render_detail.py``),
in about 0.7x the time at 64 px (``robossm bench sim``). A value the user set is kept.

Reductions are cached per mesh under ``$ROBOSSM_DATA/cache/render_meshes/``, keyed on the mesh's
compiled arrays and the settings below (a changed asset or setting is a new key, never a stale
hit); a scene's first build computes them (~1 s).
"""
from __future__ import annotations

import hashlib
import os
import tempfile
import weakref
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robossm_ros.config import option
from robossm_ros.resources import data_root

RENDER_DETAILS = ("full", "fast")
RENDER_DETAIL = "fast"
"""The default for demos, evaluation and the sim bridge: ``fast`` matches ``full`` to less than a 1 mm
move of every object (``robossm bench sim``; README "Rendering")."""
RENDER_REVISION = {"full": 1, "fast": 2}
"""Which meshes each setting draws, by revision, recorded next to the setting (results configs and
episodes, demo bags' generation record, checkpoints' training config: :func:`render_record`), so a
number says what made its images. ``fast`` 1 (records before 2026-12-24's second pass, which say no
revision): one pass, the woven basket, a bowl and a mug whole; 2: the seam-welded second pass too."""
MAX_ERROR_M = 0.0004
"""Largest geometric error of a reduced mesh (m). The wrist camera at 64 px sees ~1.2 mm per pixel at
5 cm, the agentview ~15 mm at the table."""
MIN_SAVING = 0.5
"""A mesh is reduced only if that removes at least this fraction of its faces."""
WELDED_MAX_ERROR_M = 0.0002
"""Largest geometric error of the second pass (a smooth mesh with its normal seams welded), m."""
WELDED_MIN_SAVING = 0.2
"""The second pass's reduction is kept only if it removes at least this fraction of the faces."""
MIN_FACES = 300
"""Meshes with fewer faces are left as they are (nothing to win)."""
MAX_EDGE_M = 0.25
"""No reduced face may have an edge longer than this (or than the mesh's longest, if that is longer).
MuJoCo lights per vertex (Gouraud): a table top re-triangulated into a few large faces under a spot
light is shaded differently, although its shape is the same."""
_ALGORITHM = "weld-pos-uv(-normal)+meshopt_simplify+nearest-stored-normal-maxedge-v3+welded-smooth-pass-v1"
"""Part of every cache key: what the reduction does."""


RASTERIZER_THREADS = "0"
"""llvmpipe's rasteriser threads (``LP_NUM_THREADS``) unless the environment says otherwise: none, the
frame is rasterised in the thread that renders (same pixels; faster for frames of a few tiles)."""


def configure_rasterizer() -> str:
    """Set ``LP_NUM_THREADS`` to :data:`RASTERIZER_THREADS` unless it is set, and return the value in force.

    Must run before the process's first GL context (Mesa reads it once, when its driver loads): the
    env wrapper calls it before it imports LIBERO.
    """
    return os.environ.setdefault("LP_NUM_THREADS", RASTERIZER_THREADS)


def render_record(detail: str) -> dict:
    """``{"render_detail": detail, "render_revision": n}``: how records name what the cameras drew."""
    return {"render_detail": check_render_detail(detail), "render_revision": RENDER_REVISION[detail]}


def render_detail_option(recorded: str):
    """The config field of a renderer choice (robossm_ros/config.py), ``recorded`` saying where it is kept."""
    return option(RENDER_DETAIL, choices=RENDER_DETAILS,
                  help=f"what the simulator's cameras draw: full (every mesh as shipped) or fast (visual meshes "
                       f"reduced, same physics; README Rendering); recorded {recorded}")


def check_render_detail(value: str, where: str = "render_detail") -> str:
    """Return ``value`` if it names a renderer.

    Raises:
        ValueError: naming ``where`` and the valid values.
    """
    if value not in RENDER_DETAILS:
        raise ValueError(f"{where} must be one of {', '.join(RENDER_DETAILS)}, got {value!r}")
    return value


@dataclass(frozen=True)
class MeshArrays:
    """One compiled mesh's render data (local indices, as MuJoCo stores them).

    ``vert`` (nv, 3), ``normal`` (nn, 3) and ``texcoord`` (nt, 2) or None are float32; ``face``,
    ``facenormal`` and ``facetexcoord`` (nf, 3) int32 index them per corner.
    """

    vert: np.ndarray
    normal: np.ndarray
    texcoord: np.ndarray | None
    face: np.ndarray
    facenormal: np.ndarray
    facetexcoord: np.ndarray | None

    def key(self) -> str:
        """The cache key: these arrays and every setting that shapes the reduction."""
        h = hashlib.sha1(f"{_ALGORITHM}|{MAX_ERROR_M}|{MIN_SAVING}|{MIN_FACES}|{MAX_EDGE_M}|{WELDED_MAX_ERROR_M}|"
                         f"{WELDED_MIN_SAVING}".encode())
        for a in (self.vert, self.normal, self.texcoord, self.face, self.facenormal, self.facetexcoord):
            h.update(b"-" if a is None else np.ascontiguousarray(a).tobytes())
        return h.hexdigest()


@dataclass(frozen=True)
class Reduction:
    """A reduced mesh in the same index spaces: ``face``/``facetexcoord`` index the original vertices
    and texture coordinates; ``facenormal`` indexes ``normal``, which replaces the first rows of the
    mesh's normals."""

    face: np.ndarray  # (k, 3) int32
    facenormal: np.ndarray  # (k, 3) int32
    facetexcoord: np.ndarray | None  # (k, 3) int32
    normal: np.ndarray  # (u, 3) float32


def _rows(a: np.ndarray) -> np.ndarray:
    """Each row of a 2-D array as one opaque item, for exact row-wise np.unique."""
    a = np.ascontiguousarray(a)
    return a.view(np.dtype((np.void, a.dtype.itemsize * a.shape[1]))).ravel()


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-30)


def _simplify(indices: np.ndarray, positions: np.ndarray, max_error: float) -> np.ndarray:
    import meshoptimizer  # deferred: only the fast renderer needs it (a compiled extension)

    out = np.zeros_like(indices)
    n = meshoptimizer.simplify(out, indices, positions, target_index_count=3, target_error=max_error,
                               options=meshoptimizer.SIMPLIFY_ERROR_ABSOLUTE)
    return out[:n].reshape(-1, 3)


def reduce_mesh(mesh: MeshArrays, max_error: float = MAX_ERROR_M) -> Reduction | None:
    """Simplify one visual mesh: within ``max_error`` metres keeping its texture seams (and a smooth
    mesh's normal seams); failing that, a smooth mesh within :data:`WELDED_MAX_ERROR_M` with its normal
    seams welded.

    The corners are welded where they share a position and a texture coordinate (and, in the first
    pass, for a smooth-shaded mesh, a normal), so that meshoptimizer sees an indexed mesh whose only
    seams are the ones to keep. Output corners are original corners: their position and texture
    coordinate are the original ones. Normals: a new face of a flat-shaded mesh (each face's corners
    carry its own normal, as LIBERO's scanned objects and the Panda's links do) takes the stored normal
    nearest its own direction among the original faces at its corners (an unchanged face: its own);
    a smooth-shaded mesh keeps its corners' normals (second pass: each corner the stored normal at its
    position nearest its new face's direction).

    Returns:
        the reduction, or None when the mesh is small, or neither pass would lose enough of its faces
        (:data:`MIN_SAVING`, :data:`WELDED_MIN_SAVING`) without a face with an edge longer than
        :data:`MAX_EDGE_M`.
    """
    if len(mesh.face) < MIN_FACES:
        return None
    flat = _flat(mesh)
    r = _reduce(mesh, max_error, flat, weld_normals=False)
    if r is None and not flat:
        r = _reduce(mesh, WELDED_MAX_ERROR_M, flat, weld_normals=True)
    return r


def _flat(mesh: MeshArrays) -> bool:
    """Whether the mesh is flat-shaded: (nearly) every corner carries its face's own normal."""
    V, F = mesh.vert, mesh.face.astype(np.int64)
    geometric = _unit(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]))
    return bool(np.percentile((mesh.normal[mesh.facenormal.astype(np.int64)] * geometric[:, None, :]).sum(-1), 1) > 0.999)


def _reduce(mesh: MeshArrays, max_error: float, flat: bool, weld_normals: bool) -> Reduction | None:
    """One pass of :func:`reduce_mesh` (``flat``: :func:`_flat` of the mesh; ``weld_normals``: the second
    pass, for a smooth mesh)."""
    nf = len(mesh.face)
    V = mesh.vert
    F = mesh.face.astype(np.int64)
    FN = mesh.facenormal.astype(np.int64)
    corner_pos = F.ravel()
    P = V[corner_pos]  # (3 nf, 3) corner positions
    key = [P]
    if mesh.texcoord is not None:
        key.append(mesh.texcoord[mesh.facetexcoord.ravel()])
    if not flat and not weld_normals:
        key.append(mesh.normal[FN.ravel()])
    _, first, welded = np.unique(_rows(np.hstack(key)), return_index=True, return_inverse=True)
    welded = welded.ravel()
    new = _simplify(welded.astype(np.uint32), np.ascontiguousarray(P[first], dtype=np.float32), max_error)
    k = len(new)
    if k == 0 or k > (1.0 - (WELDED_MIN_SAVING if weld_normals else MIN_SAVING)) * nf:
        return None
    corner = first[new]  # (k, 3) original corner of each new corner
    face = corner_pos[corner].astype(np.int32)
    if _longest_edge(V, face) > max(MAX_EDGE_M, _longest_edge(V, mesh.face)):
        return None
    facetex = mesh.facetexcoord.ravel()[corner].astype(np.int32) if mesh.texcoord is not None else None
    if flat:
        normals = _closest_original_normals(mesh, P, face, corner)
        # a face that survived unchanged keeps its own original normal
        n_w = len(first)

        def face_key(tri: np.ndarray) -> np.ndarray:
            t = np.sort(tri.astype(np.int64), axis=1)
            return (t[:, 0] * n_w + t[:, 1]) * n_w + t[:, 2]

        old_keys = face_key(welded.reshape(-1, 3))
        order = np.argsort(old_keys)
        at = np.minimum(np.searchsorted(old_keys[order], face_key(new)), nf - 1)
        same = old_keys[order][at] == face_key(new)
        normals[same] = mesh.normal[FN[order[at[same]], 0]]
        facenormal = np.repeat(np.arange(k, dtype=np.int32)[:, None], 3, axis=1)
    else:
        chosen = _closest_corner_normals(mesh, P, face, corner) if weld_normals else FN.ravel()[corner]
        used, compact = np.unique(chosen.ravel(), return_inverse=True)
        normals = mesh.normal[used]
        facenormal = compact.reshape(k, 3).astype(np.int32)
    if len(normals) > len(mesh.normal):  # cannot happen for MuJoCo's meshes; keep the mesh if it does
        return None
    return Reduction(face=face, facenormal=facenormal, facetexcoord=facetex,
                     normal=np.asarray(normals, dtype=np.float32))


def _longest_edge(V: np.ndarray, face: np.ndarray) -> float:
    p = V[face]
    return float(np.linalg.norm(p - np.roll(p, 1, axis=1), axis=2).max())


def _candidates(P: np.ndarray, corner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each new corner (``corner``: original corner indices, any shape), every original corner at
    the same position: (which new corner, flat index) and (that original corner) as two aligned arrays."""
    _, pid = np.unique(_rows(P), return_inverse=True)  # corner -> position id
    pid = pid.ravel()
    by_pid = np.argsort(pid, kind="stable")
    starts = np.searchsorted(pid[by_pid], np.arange(int(pid.max()) + 2))
    cp = pid[corner.ravel()]
    count = starts[cp + 1] - starts[cp]
    which = np.repeat(np.arange(corner.size), count)
    offset = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
    return which, by_pid[starts[cp][which] + offset]


def _best_per(group: np.ndarray, score: np.ndarray) -> np.ndarray:
    """Index (into ``group``/``score``) of the highest score of each group (groups 0..n-1, all present)."""
    rank = np.lexsort((score, group))
    return rank[np.r_[np.flatnonzero(np.diff(group[rank])), len(rank) - 1]]


def _closest_original_normals(mesh: MeshArrays, P: np.ndarray, face: np.ndarray, corner: np.ndarray) -> np.ndarray:
    """For each new face of a flat-shaded mesh, the original face normal closest to its own direction,
    among the original faces that touch its corners' positions.

    A flat-shaded mesh's stored normals need not be its faces' exact geometric normals (a table top's
    are all one vector); copying the nearest stored one keeps a re-triangulated plane shaded as before.
    """
    V = mesh.vert
    own = _unit(np.cross(V[face[:, 1]] - V[face[:, 0]], V[face[:, 2]] - V[face[:, 0]]))  # (k, 3)
    stored = mesh.normal[mesh.facenormal[:, 0]]  # (nf, 3): flat, so corner 0 speaks for the face
    which, cand = _candidates(P, corner)
    candidate = cand // 3  # an original face at that corner
    new_face = which // 3
    best = _best_per(new_face, (stored[candidate] * own[new_face]).sum(1))  # best candidate per new face
    out = own.copy()
    out[new_face[best]] = stored[candidate[best]]
    return out


def _closest_corner_normals(mesh: MeshArrays, P: np.ndarray, face: np.ndarray, corner: np.ndarray) -> np.ndarray:
    """For each corner of each new face of a smooth mesh whose normal seams were welded, the index of
    the stored normal, among the original corners at its position, nearest the new face's direction:
    a crease stays a crease on the side each face lies on. Returns (k, 3) indices into ``mesh.normal``."""
    V = mesh.vert
    own = _unit(np.cross(V[face[:, 1]] - V[face[:, 0]], V[face[:, 2]] - V[face[:, 0]]))  # (k, 3)
    which, cand = _candidates(P, corner)
    FN = mesh.facenormal.ravel()
    best = _best_per(which, (mesh.normal[FN[cand]] * own[which // 3]).sum(1))
    return FN[cand[best]].reshape(corner.shape)


# ----------------------------------------------------------------------------- cache
def cache_dir() -> Path:
    return data_root() / "cache" / "render_meshes"


def _load(path: Path) -> Reduction | None | bool:
    """A cached reduction, None if cached as "keep", False if absent or unreadable."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if int(z["keep"]):
                return None
            return Reduction(face=z["face"], facenormal=z["facenormal"], normal=z["normal"],
                             facetexcoord=z["facetexcoord"] if z["facetexcoord"].size else None)
    except (OSError, ValueError, KeyError):
        return False


def _store(path: Path, r: Reduction | None) -> None:
    """Write atomically (a concurrent worker may compute the same mesh); a read-only cache is skipped."""
    empty = np.zeros((0, 3), np.int32)
    arrays = {"keep": np.int8(r is None)}
    if r is not None:
        arrays |= {"face": r.face, "facenormal": r.facenormal, "normal": r.normal,
                   "facetexcoord": r.facetexcoord if r.facetexcoord is not None else empty}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".npz")
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
    except OSError:
        return


def cached_reduction(mesh: MeshArrays) -> Reduction | None:
    """:func:`reduce_mesh` through the on-disk cache."""
    path = cache_dir() / f"{mesh.key()}.npz"
    hit = _load(path) if path.is_file() else False
    if hit is not False:
        return hit
    r = reduce_mesh(mesh)
    _store(path, r)
    return r


# ----------------------------------------------------------------------------- a compiled model
def mesh_arrays(model, i: int) -> MeshArrays:
    """Mesh ``i`` of a ``mujoco.MjModel`` (copies)."""
    fa, fn = int(model.mesh_faceadr[i]), int(model.mesh_facenum[i])
    va, vn = int(model.mesh_vertadr[i]), int(model.mesh_vertnum[i])
    na, nn = int(model.mesh_normaladr[i]), int(model.mesh_normalnum[i])
    ta, tn = int(model.mesh_texcoordadr[i]), int(model.mesh_texcoordnum[i])
    textured = ta >= 0 and tn > 0
    return MeshArrays(
        vert=model.mesh_vert[va:va + vn].copy(), normal=model.mesh_normal[na:na + nn].copy(),
        texcoord=model.mesh_texcoord[ta:ta + tn].copy() if textured else None,
        face=model.mesh_face[fa:fa + fn].copy(), facenormal=model.mesh_facenormal[fa:fa + fn].copy(),
        facetexcoord=model.mesh_facetexcoord[fa:fa + fn].copy() if textured else None)


def _subtree(model, roots: set[int]) -> set[int]:
    bodies = set(roots)
    for b in range(1, model.nbody):  # parents come before children in MuJoCo's body order
        if int(model.body_parentid[b]) in bodies:
            bodies.add(b)
    return bodies


def reducible_meshes(model, cameras: list[str]) -> list[int]:
    """Meshes ``fast`` may reduce: used only by visual geoms, none on a rendered camera's body subtree.

    Args:
        model: a ``mujoco.MjModel``.
        cameras: the names of the cameras that render (a camera on the world body keeps nothing out).
    """
    import mujoco  # deferred: the simulator is loaded only with an env

    mount = {int(model.cam_bodyid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, c)]) for c in cameras}
    near = _subtree(model, mount - {0})
    users: dict[int, list[int]] = {}
    for g in np.flatnonzero(model.geom_type == mujoco.mjtGeom.mjGEOM_MESH):
        users.setdefault(int(model.geom_dataid[g]), []).append(int(g))
    return sorted(m for m, geoms in users.items()
                  if all(model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0
                         and int(model.geom_bodyid[g]) not in near for g in geoms))


@dataclass(frozen=True)
class RenderStats:
    """What :func:`apply_render_detail` did to one scene."""

    render_detail: str
    faces_drawn: int  # faces the cameras draw (meshes of the shown geom groups), after
    faces_full: int  # the same, as shipped
    meshes_reduced: int


def faces_drawn(model, geomgroup) -> int:
    """Faces of the meshes that the geoms of the shown groups (``geomgroup[g]`` true) draw."""
    import mujoco  # deferred: the simulator is loaded only with an env

    used = {int(model.geom_dataid[g]) for g in np.flatnonzero(model.geom_type == mujoco.mjtGeom.mjGEOM_MESH)
            if geomgroup[min(int(model.geom_group[g]), len(geomgroup) - 1)]}
    return int(sum(int(model.mesh_facenum[m]) for m in used))


def apply_render_detail(sim, detail: str, cameras: list[str]) -> RenderStats:
    """Give a robosuite ``MjSim``'s offscreen renderer the meshes of ``detail``.

    Call once per compiled model, after its offscreen context exists and before it renders.

    Raises:
        ValueError: an unknown ``detail``.
        RuntimeError: ``fast`` without the meshoptimizer package, or a sim without an offscreen context.
    """
    import mujoco  # deferred: the simulator is loaded only with an env

    check_render_detail(detail)
    model = sim.model._model
    context = sim._render_context_offscreen
    if context is None:
        raise RuntimeError(f"render_detail {detail!r}: the simulator has no offscreen renderer (built without cameras)")
    full = faces_drawn(model, context.vopt.geomgroup)
    if detail == "full":
        return RenderStats(detail, full, full, 0)
    try:
        import meshoptimizer  # noqa: F401  # deferred: checked here to fail in one line, before any work
    except ImportError:
        raise RuntimeError("render_detail 'fast' needs the meshoptimizer package "
                           "(pip install -r requirements.txt -c constraints.txt), or use render_detail 'full'") from None
    reduced = []
    for i in reducible_meshes(model, cameras):
        r = cached_reduction(mesh_arrays(model, i))
        if r is None:
            continue
        fa, na, k = int(model.mesh_faceadr[i]), int(model.mesh_normaladr[i]), len(r.face)
        model.mesh_face[fa:fa + k] = r.face
        model.mesh_facenormal[fa:fa + k] = r.facenormal
        if r.facetexcoord is not None:
            model.mesh_facetexcoord[fa:fa + k] = r.facetexcoord
        model.mesh_normal[na:na + len(r.normal)] = r.normal
        model.mesh_facenum[i] = k
        reduced.append(i)
    context.gl_ctx.make_current()
    for i in reduced:
        mujoco.mjr_uploadMesh(model, context.con, i)
    cull_outside_view(context, sim)
    return RenderStats(detail, faces_drawn(model, context.vopt.geomgroup), full, len(reduced))


# ----------------------------------------------------------------------------- view-frustum culling
def outside_view(model, data, camera: int, aspect: float, margin: float = 0.0) -> np.ndarray:
    """Geoms whose bounding sphere (grown by ``margin`` m) lies wholly outside camera ``camera``'s view.

    The camera looks along its frame's -z with y up and a vertical field of view ``cam_fovy``; a
    geom with ``geom_rbound`` 0 (a plane: unbounded) is never outside.

    Returns:
        (ngeom,) bool.
    """
    rel = (data.geom_xpos - data.cam_xpos[camera]) @ data.cam_xmat[camera].reshape(3, 3)  # camera frame
    x, y, depth = rel[:, 0], rel[:, 1], -rel[:, 2]
    r = model.geom_rbound + margin
    half_v = np.radians(model.cam_fovy[camera]) / 2
    half_h = np.arctan(np.tan(half_v) * aspect)
    out = depth < -r  # behind the camera
    for coord, half in ((y, half_v), (-y, half_v), (x, half_h), (-x, half_h)):
        out |= coord * np.cos(half) - depth * np.sin(half) > r  # beyond a side plane
    return out & (model.geom_rbound > 0)


def cull_outside_view(context, sim) -> None:
    """Make a robosuite offscreen render context skip the geoms each camera cannot see.

    Before each render the geoms outside that camera's frustum move to a geom group the context
    does not show, and back after it (``geom_group`` only selects what is drawn; physics never reads
    it). A margin of 1 cm on every bounding sphere keeps the test conservative.
    """
    model, data = sim.model._model, sim.data._data
    shown = np.asarray(context.vopt.geomgroup).astype(bool)
    hidden = [g for g in range(len(shown)) if not shown[g]]
    if not hidden:
        return
    draw = type(context).render
    owner = weakref.ref(context)  # the context holds this function: no reference cycle keeps it alive

    def render(width, height, camera_id=None, segmentation=False):
        if camera_id is None or camera_id < 0:
            return draw(owner(), width, height, camera_id=camera_id, segmentation=segmentation)
        groups = model.geom_group.copy()
        model.geom_group[outside_view(model, data, camera_id, width / height, margin=0.01)] = hidden[0]
        try:
            return draw(owner(), width, height, camera_id=camera_id, segmentation=segmentation)
        finally:
            model.geom_group[:] = groups

    context.render = render
