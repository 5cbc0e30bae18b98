"""The fused (numba) Longhorn scan: equal to the step-by-step recurrence, exact gradients, and the same model
as the blockwise path (float64 unless stated)."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from robossm_ros.models import longhorn as lh
from robossm_ros.models import longhorn_fused as lf
from robossm_ros.models.longhorn import LonghornStack, ScanOptions, longhorn_eps, longhorn_scan, longhorn_update

pytestmark = pytest.mark.skipif(not lf.fused_available(), reason=f"numba missing: {lf.unavailable_reason()}")


def step_loop(x, k, q, eps, s0):
    """The recurrence as the control step runs it: longhorn_update, one step at a time."""
    s, ys = s0, []
    for t in range(x.shape[1]):
        s, y = longhorn_update(s, x[:, t], k[:, t], q[:, t], eps[:, t])
        ys.append(y)
    return torch.stack(ys, 1), s


def inputs(B=2, T=7, d=5, m=3, seed=0, dtype=torch.float64, grad=False):
    """x, k, q, beta (B, T, .), s0 (B, d, m); beta in (0, 1) as the model's sigmoid gives it."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(B, T, d, generator=g, dtype=dtype)
    k = torch.randn(B, T, m, generator=g, dtype=dtype)
    q = torch.randn(B, T, m, generator=g, dtype=dtype)
    beta = torch.sigmoid(torch.randn(B, T, d, generator=g, dtype=dtype))
    s0 = torch.randn(B, d, m, generator=g, dtype=dtype)
    ts = [x, k, q, beta, s0]
    return [t.requires_grad_() for t in ts] if grad else ts


@pytest.mark.parametrize("T", [1, 7, 67, 130])
@pytest.mark.parametrize("gamma", [1.0, 0.6])
def test_forward_equals_step_loop(T, gamma):
    """y and s_T equal the longhorn_update loop, from beta (eps inside the kernel) and from eps, across the
    kernel's block boundaries (64) and its channel groups (d = 37: 16 + 16 + 5)."""
    x, k, q, beta, s0 = inputs(B=3, T=T, d=37, m=16, seed=T)
    eps = longhorn_eps(beta, k, gamma)
    y_ref, s_ref = step_loop(x, k, q, eps, s0)
    for y, s in (lf.fused_scan(x, k, q, gamma * beta, s0, from_beta=True),
                 lf.fused_scan(x, k, q, eps, s0, from_beta=False)):
        torch.testing.assert_close(y, y_ref, rtol=1e-10, atol=1e-10)
        torch.testing.assert_close(s, s_ref, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("T,block", [(1, 64), (7, 3), (67, 64)])
def test_gradcheck_from_beta(T, block):
    """Gradients to x, k, q, beta and s0 (k also through eps's k.k), with gamma != 1 scaling beta outside."""
    ins = inputs(B=2, T=T, d=3 if T > 7 else 18, m=2, seed=1, grad=True)

    def f(x, k, q, beta, s0):
        return lf.fused_scan(x, k, q, 0.7 * beta, s0, from_beta=True, block=block)
    assert torch.autograd.gradcheck(f, ins, eps=1e-6, atol=1e-8, rtol=1e-6, fast_mode=T > 1)


def test_gradcheck_from_eps():
    x, k, q, beta, s0 = inputs(B=2, T=9, d=4, m=3, seed=2)
    ins = [t.detach().requires_grad_() for t in (x, k, q, longhorn_eps(beta, k), s0)]
    assert torch.autograd.gradcheck(lambda *a: lf.fused_scan(*a, from_beta=False, block=4), ins,
                                    eps=1e-6, atol=1e-8, rtol=1e-6)


def test_gradients_equal_step_loop_and_only_asked_ones_returned():
    """A larger case than gradcheck affords (two channel groups, three blocks), against autograd through the
    loop; a scan with only some inputs requiring grad gives those and leaves the others' .grad None."""
    ins = inputs(B=2, T=150, d=20, m=16, seed=3, grad=True)
    y, s = lf.fused_scan(*ins[:3], 0.8 * ins[3], ins[4])
    w_y, w_s = torch.randn_like(y), torch.randn_like(s)
    grads = torch.autograd.grad((y * w_y).sum() + (s * w_s).sum(), ins)
    ref_ins = [t.detach().requires_grad_() for t in ins]
    y_r, s_r = step_loop(*ref_ins[:3], longhorn_eps(ref_ins[3], ref_ins[1], 0.8), ref_ins[4])
    ref = torch.autograd.grad((y_r * w_y).sum() + (s_r * w_s).sum(), ref_ins)
    for name, g, r in zip(("x", "k", "q", "beta", "s0"), grads, ref):
        torch.testing.assert_close(g, r, rtol=1e-10, atol=1e-10, msg=f"gradient wrt {name}")
    x, k, q, beta, s0 = (t.detach() for t in ins)
    x.requires_grad_()
    y, _ = lf.fused_scan(x, k, q, beta, s0)
    y.sum().backward()
    assert x.grad is not None and k.grad is None and beta.grad is None


def test_float32_agrees_with_float64():
    x, k, q, beta, s0 = inputs(B=2, T=200, d=40, m=16, seed=4, grad=True)
    y64, s64 = lf.fused_scan(x, k / 4, q, beta, s0)
    g64 = torch.autograd.grad(y64.square().mean() + s64.square().mean(), (x, k, beta))
    ins32 = [t.detach().float().requires_grad_() for t in (x, k, q, beta, s0)]
    y32, s32 = lf.fused_scan(ins32[0], ins32[1] / 4, *ins32[2:])
    assert y32.dtype == s32.dtype == torch.float32
    g32 = torch.autograd.grad(y32.square().mean() + s32.square().mean(), (ins32[0], ins32[1], ins32[3]))
    torch.testing.assert_close(y32.double(), y64, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(s32.double(), s64, rtol=1e-4, atol=1e-5)
    for a, b in zip(g32, g64):
        torch.testing.assert_close(a.double(), b, rtol=1e-3, atol=1e-6)


def test_backward_keeps_one_state_per_block(monkeypatch):
    """What autograd saves grows with T / block (the boundary states), not with T state matrices; without
    gradients (prefill) no states are stored at all, even when the inputs require grad."""
    B, T, d, m, block = 1, 256, 32, 16, 16
    ins = inputs(B=B, T=T, d=d, m=m, grad=True)
    sizes = []

    def pack(t):
        sizes.append(t.numel())
        return t
    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        y, s = lf.fused_scan(*ins, block=block)
    (y.sum() + s.sum()).backward()
    assert sum(sizes) <= 5 * B * T * d + B * (T // block + 1) * d * m, sizes
    kernel, stored = lf._forward_kernel, []

    def spy(*args):
        stored.append(args[10].shape)  # saved: (B, stored states, m, d)
        return kernel(*args)
    monkeypatch.setattr(lf, "_forward_kernel", spy)
    lf.fused_scan(*ins, block=block)
    with torch.no_grad():
        lf.fused_scan(*ins, block=block)
    with torch.inference_mode():
        lf.fused_scan(*ins, block=block)
    assert stored == [(B, T // block, m, d), (B, 0, m, d), (B, 0, m, d)]


@pytest.mark.parametrize("gamma", [1.0, 0.7])
def test_stack_fused_equals_blockwise(gamma):
    """The whole LonghornStack: outputs, final states, and gradients to the input and every parameter."""
    torch.manual_seed(0)
    stack = LonghornStack(d_model=12, n_layer=2, d_state=4).double()
    h = torch.randn(2, 45, 12, dtype=torch.float64, requires_grad=True)
    results = {}
    for scan in ("fused", "blockwise"):
        stack.set_runtime(scan=scan, block=8)
        out, st = stack(h, gamma=gamma)
        grads = torch.autograd.grad(out.square().sum() + sum(s.sum() for s in st.ssm), [h, *stack.parameters()])
        results[scan] = (out, st, grads)
    (o_f, st_f, g_f), (o_b, st_b, g_b) = results["fused"], results["blockwise"]
    torch.testing.assert_close(o_f, o_b, rtol=1e-10, atol=1e-10)
    for a, b in zip(st_f.ssm + st_f.conv, st_b.ssm + st_b.conv):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10)
    for (name, _), a, b in zip([("h", None), *stack.named_parameters()], g_f, g_b):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-10, msg=f"gradient wrt {name}")


def test_longhorn_scan_fused_equals_blockwise_and_continues_state():
    x, k, q, beta, s0 = inputs(B=2, T=50, d=6, m=4, seed=5)
    eps = longhorn_eps(beta, k)
    ref = longhorn_scan(x, k, q, eps, s0, ScanOptions("blockwise", 8))
    got = longhorn_scan(x, k, q, eps, s0, ScanOptions("fused", 8))
    for a, b in zip(got, ref):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10)
    y1, s1 = longhorn_scan(x[:, :21], k[:, :21], q[:, :21], eps[:, :21], s0, ScanOptions("fused"))
    y2, s2 = longhorn_scan(x[:, 21:], k[:, 21:], q[:, 21:], eps[:, 21:], s1, ScanOptions("fused"))
    torch.testing.assert_close(torch.cat([y1, y2], 1), ref[0], rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(s2, ref[1], rtol=1e-10, atol=1e-10)


def test_default_scan_is_fused_and_falls_back_without_numba(monkeypatch):
    assert ScanOptions().scan == "fused" and LonghornStack(8, 1, 4).scan_options.scan == "fused"
    monkeypatch.setattr(lh, "fused_available", lambda: False)
    assert ScanOptions().scan == "blockwise"
    with pytest.raises(ValueError, match="numba"):
        ScanOptions("fused")


def test_other_dtypes_take_the_blockwise_path():
    """bfloat16 is not compiled for: 'fused' runs it through the blockwise loop instead of failing."""
    x, k, q, beta, s0 = (t.to(torch.bfloat16) for t in inputs(T=5))
    eps = longhorn_eps(beta, k)
    got = longhorn_scan(x, k, q, eps, s0, ScanOptions("fused"))
    ref = longhorn_scan(x, k, q, eps, s0, ScanOptions("blockwise"))
    for a, b in zip(got, ref):
        assert torch.equal(a, b)


def test_bad_inputs_say_what_was_expected():
    x, k, q, beta, s0 = inputs()
    with pytest.raises(ValueError, match=r"s0 should have shape \(2, 5, 3\)"):
        lf.fused_scan(x, k, q, beta, s0[:, :4])
    with pytest.raises(ValueError, match="k, q"):
        lf.fused_scan(x[0], k, q, beta, s0)
    with pytest.raises(TypeError, match="one of"):
        lf.fused_scan(x.float(), k, q, beta, s0)
    with pytest.raises(ValueError, match="block"):
        lf.fused_scan(x, k, q, beta, s0, block=0)


def test_warm_up_returns_ready_in_any_grad_mode():
    assert lf.warm_up() is True
    with torch.inference_mode():
        assert lf.warm_up() is True


def _read_only_command(site: Path, code: str) -> list[str]:
    """``python -c code`` with ``site`` read-only: a read-only bind mount in a private mount namespace when
    running as root (root ignores file modes), else the files' modes."""
    if os.geteuid() != 0:
        for p in [site, *site.rglob("*")]:
            p.chmod(0o555 if p.is_dir() else 0o444)
        return [sys.executable, "-c", code]
    probe = subprocess.run(["unshare", "-m", "true"], capture_output=True) if shutil.which("unshare") else None
    if probe is None or probe.returncode:
        pytest.skip("running as root without unshare -m: cannot make the package read-only")
    script = f'mount --bind {site} {site} && mount -o remount,ro,bind {site} && exec "$0" -c "$1"'
    return ["unshare", "-m", "sh", "-c", script, sys.executable, code]


@pytest.mark.skipif(not os.environ.get("ROBOSSM_TEST_COMPILE"),
                    reason="opt-in (ROBOSSM_TEST_COMPILE=1): compiles the kernels afresh twice (~35 s)")
def test_cache_works_from_a_read_only_package(tmp_path):
    """A read-only install: numba cannot write next to the module and caches under the user's directory
    instead; a second process then loads from there. NUMBA_CACHE_DIR, when set, is used instead."""
    site = tmp_path / "site"
    pkg = site / "robossm_ros"
    shutil.copytree(Path(lf.__file__).resolve().parents[1], pkg, ignore=shutil.ignore_patterns("__pycache__"))
    home = tmp_path / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME")}
    env.update(HOME=str(home), PYTHONPATH=str(site))
    code = ("import time, robossm_ros.models.longhorn_fused as lf; "
            f"assert lf.__file__.startswith({str(pkg)!r}), lf.__file__; t = time.perf_counter(); lf.warm_up(); "
            "print(time.perf_counter() - t)")
    cmd = _read_only_command(site, code)
    try:
        runs = []
        for _ in range(2):
            r = subprocess.run(cmd, env=env, cwd=tmp_path, capture_output=True, text=True)
            assert r.returncode == 0, r.stderr
            runs.append(float(r.stdout.split()[-1]))
        assert list(home.rglob("*.nbi")), "numba wrote no cache index under the user's cache directory"
        assert not list(pkg.rglob("*.nbi"))
        assert runs[1] < runs[0] / 3, runs  # the second process loaded, not compiled
        env["NUMBA_CACHE_DIR"] = str(tmp_path / "nb")
        r = subprocess.run(cmd, env=env, cwd=tmp_path, capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        assert list((tmp_path / "nb").rglob("*.nbi"))
    finally:
        for p in [site, *site.rglob("*")]:
            p.chmod(0o755 if p.is_dir() else 0o644)
