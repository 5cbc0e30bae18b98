"""render_detail: reduced visual meshes keep texture seams and physics; culling changes no pixel; the
setting travels into demo bags."""
import numpy as np
import pytest

from robossm_ros.data.bag_read import bag_render_detail, read_episode
from robossm_ros.data.bag_write import write_episode
from robossm_ros.sim import render_detail as R
from tests.data.bag_helpers import random_episode

TASK = "pick_up_the_cream_cheese_and_place_it_in_the_basket"


def textured_grid(n: int = 40, seam_at: float | None = 0.5, side: float = 0.2) -> R.MeshArrays:
    """A flat-shaded square of ``side`` metres and 2 n^2 faces as a triangle soup (every corner its own
    vertex, as LIBERO's .msh meshes are), textured with uv = (x, y) / side; with ``seam_at`` the texture
    has two charts split at x / side = seam_at (uv.x shifted by 10 on the right), so the positions on
    that line carry two texture coordinates."""
    xs = np.linspace(0, 1, n + 1)
    quads = [((xs[i], xs[j]), (xs[i + 1], xs[j]), (xs[i + 1], xs[j + 1]), (xs[i], xs[j + 1]))
             for i in range(n) for j in range(n)]
    corners, uvs = [], []
    for a, b, c, d in quads:
        right = seam_at is not None and a[0] >= seam_at - 1e-9
        for tri in ((a, b, c), (a, c, d)):
            for x, y in tri:
                corners.append((side * x, side * y, 0.0))
                uvs.append((x + (10.0 if right else 0.0), y))
    vert = np.array(corners, np.float32)
    nf = len(vert) // 3
    face = np.arange(3 * nf, dtype=np.int32).reshape(nf, 3)
    normal = np.tile(np.array([[0.0, 0.0, 1.0]], np.float32), (3 * nf, 1))
    return R.MeshArrays(vert=vert, normal=normal, texcoord=np.array(uvs, np.float32), face=face,
                        facenormal=face.copy(), facetexcoord=face.copy())


def test_a_flat_textured_soup_reduces_and_keeps_its_seam():
    mesh = textured_grid()
    r = R.reduce_mesh(mesh)
    assert r is not None and len(r.face) < 0.1 * len(mesh.face)
    p = mesh.vert[r.face]  # (k, 3, 3): only original vertices
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
    assert area == pytest.approx(0.04, abs=1e-6)  # the square is still covered, once
    uv = mesh.texcoord[r.facetexcoord]  # (k, 3, 2)
    chart = uv[..., 0] >= 5.0
    assert (chart.all(axis=1) | ~chart.any(axis=1)).all()  # no face mixes the two charts
    # every corner's texture coordinate is its position's, in its own chart: textures stay put
    np.testing.assert_allclose(uv[..., 0] - 10.0 * chart, p[..., 0] / 0.2, atol=1e-5)
    np.testing.assert_allclose(uv[..., 1], p[..., 1] / 0.2, atol=1e-5)
    np.testing.assert_allclose(r.normal[r.facenormal], np.broadcast_to([0, 0, 1], (len(r.face), 3, 3)), atol=1e-6)


def test_a_smooth_mesh_pinned_by_normal_seams_takes_the_second_pass():
    """Every position of this smooth-shaded grid carries two normals (up, and tilted 10 degrees): with its
    normal seams kept nothing can collapse, as with the woven basket; welded, it reduces, and each new
    corner takes the stored normal nearest its face's direction (up)."""
    grid = textured_grid(seam_at=None, side=0.15)
    up, tilted = np.array([0, 0, 1], np.float32), np.array([np.sin(0.17), 0, np.cos(0.17)], np.float32)
    normal = np.where((np.arange(len(grid.normal)) % 2 == 0)[:, None], up, tilted).astype(np.float32)
    mesh = R.MeshArrays(grid.vert, normal, grid.texcoord, grid.face, grid.facenormal, grid.facetexcoord)
    assert R._reduce(mesh, R.MAX_ERROR_M, R._flat(mesh), weld_normals=False) is None  # the seams pin every vertex
    r = R.reduce_mesh(mesh)
    assert r is not None and len(r.face) < 0.2 * len(mesh.face)
    has_up = {}  # position -> whether an original corner there carries the up normal
    for corner, v in enumerate(mesh.face.ravel()):
        key = tuple(mesh.vert[v])
        has_up[key] = has_up.get(key, False) or corner % 2 == 0
    chosen = r.normal[r.facenormal].reshape(-1, 3)
    wants_up = np.array([has_up[tuple(mesh.vert[v])] for v in r.face.ravel()])
    assert wants_up.any()  # a corner that can take the up normal (its face's direction) does
    np.testing.assert_array_equal(chosen[wants_up], np.broadcast_to(up, (int(wants_up.sum()), 3)))
    p = mesh.vert[r.face]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
    assert area == pytest.approx(0.15 ** 2, abs=1e-6)


def test_small_or_irreducible_meshes_are_kept():
    assert R.reduce_mesh(textured_grid(n=8)) is None  # 128 faces < MIN_FACES
    # a 1 m table top would become a few faces longer than MAX_EDGE_M: MuJoCo lights per vertex
    assert R.reduce_mesh(textured_grid(side=1.0)) is None
    rng = np.random.default_rng(0)  # a cloud of unrelated triangles: nothing to collapse within 0.4 mm
    vert = rng.uniform(0, 1, (3 * 400, 3)).astype(np.float32)
    face = np.arange(len(vert), dtype=np.int32).reshape(-1, 3)
    n = np.cross(vert[face[:, 1]] - vert[face[:, 0]], vert[face[:, 2]] - vert[face[:, 0]])
    normal = np.repeat(n / np.linalg.norm(n, axis=1, keepdims=True), 3, axis=0).astype(np.float32)
    assert R.reduce_mesh(R.MeshArrays(vert, normal, None, face, face.copy(), None)) is None


def test_the_cache_is_keyed_on_the_arrays(tmp_path, monkeypatch):
    monkeypatch.setenv("ROBOSSM_DATA", str(tmp_path))
    mesh = textured_grid()
    first = R.cached_reduction(mesh)
    files = list(R.cache_dir().glob("*.npz"))
    assert len(files) == 1 and files[0].stem == mesh.key()
    again = R.cached_reduction(mesh)
    np.testing.assert_array_equal(first.face, again.face)
    moved = R.MeshArrays(mesh.vert + np.float32(0.05), mesh.normal, mesh.texcoord, mesh.face, mesh.facenormal,
                         mesh.facetexcoord)
    assert moved.key() != mesh.key()
    R.cached_reduction(moved)
    assert len(list(R.cache_dir().glob("*.npz"))) == 2
    R.cached_reduction(textured_grid(n=8))  # "keep as is" is cached too
    assert R.cached_reduction(textured_grid(n=8)) is None and len(list(R.cache_dir().glob("*.npz"))) == 3


def test_bad_setting_is_one_line():
    with pytest.raises(ValueError, match="render_detail must be one of full, fast, got 'quick'"):
        R.check_render_detail("quick")


def test_demo_bags_record_the_renderer(tmp_path):
    ep = random_episode(steps=5)
    ep.info.render_detail = "fast"
    write_episode(tmp_path / "fast", ep)
    assert bag_render_detail(tmp_path / "fast") == ("fast", None)  # fast's first revision said none
    assert read_episode(tmp_path / "fast").info.render_detail == "fast"
    ep.info.generation = {"render_revision": R.RENDER_REVISION["fast"]}
    write_episode(tmp_path / "fast2", ep)
    assert bag_render_detail(tmp_path / "fast2") == ("fast", R.RENDER_REVISION["fast"])
    ep.info.render_detail, ep.info.generation = "", {}  # a bag recorded elsewhere says nothing
    write_episode(tmp_path / "unknown", ep)
    assert bag_render_detail(tmp_path / "unknown") == ("", None)


def test_fast_changes_what_is_drawn_not_the_physics(tmp_path, monkeypatch):
    """Two envs of one scene, full and fast, stepped with the same actions: the simulator states are
    equal bit for bit, fast draws far fewer faces, and its images stay close to full's."""
    monkeypatch.setenv("ROBOSSM_DATA", str(tmp_path))
    from robossm_ros.sim.libero_env import LiberoEnv

    envs = {d: LiberoEnv("libero_object", TASK, render_detail=d) for d in R.RENDER_DETAILS}
    try:
        obs = {d: e.reset(3) for d, e in envs.items()}
        assert envs["fast"].render_stats.faces_drawn < 0.5 * envs["full"].render_stats.faces_drawn
        assert envs["full"].render_stats.faces_drawn == envs["full"].render_stats.faces_full
        actions = np.random.default_rng(0).uniform(-0.6, 0.6, (12, 7))
        for a in actions:
            obs = {d: e.step(a)[0] for d, e in envs.items()}
            np.testing.assert_array_equal(envs["full"].get_sim_state(), envs["fast"].get_sim_state())
        for cam in ("agentview", "wrist"):
            diff = np.abs(obs["full"][cam].astype(int) - obs["fast"][cam].astype(int))
            assert 0 < diff.mean() < 2.0, (cam, diff.mean())
    finally:
        for e in envs.values():
            e.close()


def test_culling_changes_no_pixel(tmp_path, monkeypatch):
    """Each camera renders the same pixels with and without the view-frustum culling."""
    monkeypatch.setenv("ROBOSSM_DATA", str(tmp_path))
    from robossm_ros.sim.libero_env import LiberoEnv

    with LiberoEnv("libero_object", TASK, render_detail="fast") as env:
        env.reset(3)
        sim = env.sim
        context = sim._render_context_offscreen
        culled = context.render
        plain = type(context).render.__get__(context)
        rng = np.random.default_rng(1)
        for _ in range(4):
            for _ in range(8):
                env.step(rng.uniform(-1, 1, 7))
            for cam in ("agentview", "robot0_eye_in_hand"):
                context.render = culled
                a = sim.render(camera_name=cam, width=64, height=64)
                context.render = plain
                b = sim.render(camera_name=cam, width=64, height=64)
                np.testing.assert_array_equal(a, b)
        context.render = culled


def test_configure_rasterizer_keeps_what_the_user_set(monkeypatch):
    monkeypatch.delenv("LP_NUM_THREADS", raising=False)
    assert R.configure_rasterizer() == R.RASTERIZER_THREADS
    monkeypatch.setenv("LP_NUM_THREADS", "2")
    assert R.configure_rasterizer() == "2"


_FRAMES = """
import sys
import numpy as np
from robossm_ros.sim.libero_env import LiberoEnv
with LiberoEnv("libero_object", sys.argv[1], render_detail="fast") as env:
    frames = [env.reset(3)]
    for a in np.random.default_rng(0).uniform(-0.8, 0.8, (6, 7)):
        frames.append(env.step(a)[0])
np.save(sys.argv[2], np.stack([np.concatenate([f["agentview"], f["wrist"]]) for f in frames]))
"""


def test_rasterizer_threads_change_no_pixel(tmp_path):
    """The same episode rendered with llvmpipe's worker threads and without them (each in its own
    process: Mesa reads the setting once) gives the same bytes."""
    import os
    import subprocess
    import sys

    out = {}
    for threads in ("2", "0"):
        env = dict(os.environ, LP_NUM_THREADS=threads, ROBOSSM_DATA=str(tmp_path))
        out[threads] = tmp_path / f"frames_{threads}.npy"
        subprocess.run([sys.executable, "-c", _FRAMES, TASK, str(out[threads])], env=env, check=True, timeout=300)
    a, b = np.load(out["2"]), np.load(out["0"])
    assert a.shape[0] == 7 and a.std() > 10  # real frames, not blank ones
    np.testing.assert_array_equal(a, b)
