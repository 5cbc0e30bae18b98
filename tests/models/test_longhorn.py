"""Longhorn recurrence and block: one update, many paths, all equal (float64 unless stated)."""
import math
import os
import warnings
from copy import deepcopy

import pytest
import torch

from robossm_ros.models import longhorn as lh
from robossm_ros.models.compiled import CompiledOrEager
from robossm_ros.models.longhorn import LonghornStack, ScanOptions, longhorn_eps, longhorn_scan


def reference_scan(x, k, q, eps, s0):
    """The recurrence written out independently of longhorn.py (explicit outer products), no tricks."""
    s, ys = s0.clone(), []
    for t in range(x.shape[1]):
        decay = 1 - torch.einsum("bd,bm->bdm", eps[:, t], k[:, t] ** 2)
        s = decay * s + torch.einsum("bd,bm->bdm", eps[:, t] * x[:, t], k[:, t])
        ys.append(torch.einsum("bdm,bm->bd", s, q[:, t]))
    return torch.stack(ys, 1), s


def scan_inputs(B=2, T=37, d=6, m=4, seed=0, dtype=torch.float64, grad=False):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(B, T, d, generator=g, dtype=dtype)
    k = torch.randn(B, T, m, generator=g, dtype=dtype)
    q = torch.randn(B, T, m, generator=g, dtype=dtype)
    beta = torch.sigmoid(torch.randn(B, T, d, generator=g, dtype=dtype))
    eps = longhorn_eps(beta, k)
    s0 = torch.randn(B, d, m, generator=g, dtype=dtype)
    ts = [x, k, q, eps, s0]
    if grad:
        ts = [t.detach().requires_grad_() for t in ts]
    return ts


def tiny_stack(seed=0):
    torch.manual_seed(seed)
    return LonghornStack(d_model=8, n_layer=2, d_state=4).double()


OPTIONS = [ScanOptions("blockwise", 1), ScanOptions("blockwise", 5), ScanOptions("blockwise", 32),
           ScanOptions("chunked", 4), ScanOptions("chunked", 16), ScanOptions("chunked", 64)]


def test_eps_keeps_every_decay_in_unit_interval():
    x, k, q, eps, s0 = scan_inputs()
    decay = 1 - eps.unsqueeze(-1) * (k * k).unsqueeze(-2)
    assert bool((decay > 0).all()) and bool((decay <= 1).all())


@pytest.mark.parametrize("opts", OPTIONS, ids=lambda o: f"{o.scan}{o.block}")
def test_whole_sequence_paths_equal_reference(opts):
    x, k, q, eps, s0 = scan_inputs()
    y_ref, s_ref = reference_scan(x, k, q, eps, s0)
    y, s = longhorn_scan(x, k, q, eps, s0, opts)
    torch.testing.assert_close(y, y_ref, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(s, s_ref, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("opts", [ScanOptions("blockwise", 8), ScanOptions("chunked", 8)], ids=["blockwise", "chunked"])
def test_gradients_equal_plain_loop(opts):
    ins = scan_inputs(T=29, grad=True)
    y, s = longhorn_scan(*ins[:4], ins[4], opts)  # checkpointed blocks / chunks
    w_y, w_s = torch.randn_like(y), torch.randn_like(s)
    grads = torch.autograd.grad((y * w_y).sum() + (s * w_s).sum(), ins)
    ref_ins = [t.detach().requires_grad_() for t in ins]
    y_r, s_r = reference_scan(*ref_ins)
    ref = torch.autograd.grad((y_r * w_y).sum() + (s_r * w_s).sum(), ref_ins)
    for name, g, r in zip(("x", "k", "q", "eps", "s0"), grads, ref):
        torch.testing.assert_close(g, r, rtol=1e-9, atol=1e-9, msg=f"gradient wrt {name}")


def test_backward_keeps_one_state_per_block_not_per_step():
    """Memory bound: what autograd keeps for backward grows with T / block, not with T state matrices."""
    B, d, m = 1, 64, 16

    def saved_state_sized(T, block):
        ins = scan_inputs(B=B, T=T, d=d, m=m, grad=True)
        count = [0]

        def pack(t):
            if t.numel() >= d * m:
                count[0] += t.numel() // (d * m)
            return t
        with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
            y, s = longhorn_scan(*ins, ScanOptions("blockwise", block))
        (y.sum() + s.sum()).backward()
        return count[0]

    # 4x the steps -> about 4x the block boundaries; a per-step tape would keep >= T states
    n64, n256 = saved_state_sized(64, 16), saved_state_sized(256, 16)
    assert n256 < 256 / 2, n256
    assert n256 <= 4 * n64 + 4


def test_chunked_scan_survives_float32_overflow_case():
    """One key coordinate dominates: log-decay ~ -3.6 per step, so a 32-step chunk reaches ~-115 and
    exp(-logA) overflows float32. The guard redoes such chunks in float64."""
    B, T, d, m = 1, 64, 8, 4
    x, k, q, _, s0 = scan_inputs(B, T, d, m, dtype=torch.float32)
    k = torch.full((B, T, m), 0.05)
    k[..., 0] = 6.0  # k.k ~ 36: eps k_0^2 ~ 0.97 at beta ~ 0.9
    beta = torch.full((B, T, d), 0.9)
    eps = longhorn_eps(beta, k)
    log_a = torch.log1p(-(eps.unsqueeze(-1) * (k * k).unsqueeze(-2)))
    assert float(log_a.cumsum(1)[:, 31].min()) < -88  # the naive closed form would overflow here
    assert not torch.isfinite(torch.exp(-log_a.cumsum(1))).all()
    y, s = longhorn_scan(x, k, q, eps, s0, ScanOptions("chunked", 32))
    y_ref, s_ref = reference_scan(*(t.double() for t in (x, k, q, eps, s0)))
    assert torch.isfinite(y).all() and torch.isfinite(s).all()
    torch.testing.assert_close(y.double(), y_ref, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(s.double(), s_ref, rtol=1e-4, atol=1e-5)


def test_step_by_step_equals_whole_sequence():
    stack = tiny_stack()
    h = torch.randn(3, 45, 8, dtype=torch.float64)
    for opts in (ScanOptions("blockwise", 8), ScanOptions("chunked", 16)):
        stack.scan_options = opts
        full, st_full = stack(h)
        st, outs = None, []
        for t in range(h.shape[1]):
            out, st = stack(h[:, t:t + 1], st)
            outs.append(out)
        torch.testing.assert_close(torch.cat(outs, 1), full, rtol=1e-9, atol=1e-9)
        for a, b in zip(st.ssm + st.conv, st_full.ssm + st_full.conv):
            torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-9)
        assert st.steps == st_full.steps == 45


@pytest.mark.parametrize("mode", ["no_grad", "inference_mode"])
def test_inference_step_path_equals_whole_sequence(mode):
    """Without autograd, T == 1 takes the mixer's fused step path; it must match the whole-sequence scan."""
    stack = tiny_stack(2)
    h = torch.randn(2, 40, 8, dtype=torch.float64)
    full, st_full = stack(h)
    ctx = torch.no_grad if mode == "no_grad" else torch.inference_mode
    with ctx():
        _, st = stack(h[:, :5])
        keep = st.clone()
        outs = []
        for t in range(5, h.shape[1]):
            out, st = stack(h[:, t:t + 1], st, gamma=1.0)
            outs.append(out)
        stack(h[:, 5:6], keep)  # stepping from a state leaves it unchanged
        _, again = stack(h[:, :5])
    torch.testing.assert_close(torch.cat(outs, 1), full[:, 5:], rtol=1e-9, atol=1e-9)
    for a, b in zip(st.ssm + st.conv, st_full.ssm + st_full.conv):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-9)
    for a, b in zip(keep.ssm + keep.conv, again.ssm + again.conv):
        assert torch.equal(a, b)
    # conv states from a step and from a whole sequence have the standard strides (compile_step's guards
    # check strides), also at B == 1 where a slice of a longer tensor still counts as contiguous
    _, st1 = stack(h[:1])
    with ctx():
        _, st1_step = stack(h[:1, :1], st1)
    for c in st.conv + st_full.conv + st1.conv + st1_step.conv:
        assert lh._standard_strides(c) is c
    # gamma < 1 in the step path equals gamma < 1 in the whole-sequence path
    ref, _ = stack(h[:, :6], gamma=0.6)
    with ctx():
        _, st = stack(h[:, :5], gamma=0.6)
        out, _ = stack(h[:, 5:6], st, gamma=0.6)
    torch.testing.assert_close(out, ref[:, 5:], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("pieces", [(1, 7, 8, 13, 3), (2, 2, 2), (31, 1, 33)])
def test_state_carries_across_calls_and_block_boundaries(pieces):
    stack = tiny_stack(1)
    stack.scan_options = ScanOptions("blockwise", 8)
    T = sum(pieces)
    h = torch.randn(2, T, 8, dtype=torch.float64)
    full, _ = stack(h)
    st, outs, t0 = None, [], 0
    for n in pieces:
        out, st = stack(h[:, t0:t0 + n], st)
        outs.append(out)
        t0 += n
    torch.testing.assert_close(torch.cat(outs, 1), full, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("T", [16, 17, 50])
def test_long_inference_sequences_run_in_pieces_with_the_same_result(T, monkeypatch):
    """Without gradients a sequence longer than INFERENCE_CHUNK runs piece by piece (the state carried): the
    same features and state as in one call (float64), with and without a starting state."""
    monkeypatch.setattr(lh, "INFERENCE_CHUNK", 16)
    stack = tiny_stack(2)
    h = torch.randn(2, T + 5, 8, dtype=torch.float64)
    _, start = stack(h[:, :5])
    for state in (None, start):
        with torch.enable_grad():  # gradients on: one call
            whole, whole_state = stack(h[:, 5:], state)
        calls = []
        real = lh.LonghornMixer.forward

        def counting(self, *a, **k):
            calls.append(a[0].shape[1])
            return real(self, *a, **k)
        monkeypatch.setattr(lh.LonghornMixer, "forward", counting)
        with torch.no_grad():
            pieces, piece_state = stack(h[:, 5:], state)
        monkeypatch.setattr(lh.LonghornMixer, "forward", real)
        pieces_n = [min(16, T - i) for i in range(0, T, 16)]  # a 1-step piece takes the step path instead
        assert calls == [n for n in pieces_n if n > 1 for _ in stack.mixers]
        torch.testing.assert_close(pieces, whole.detach(), rtol=1e-12, atol=1e-12)
        for a, b in zip(piece_state.ssm + piece_state.conv, whole_state.ssm + whole_state.conv):
            torch.testing.assert_close(a, b.detach(), rtol=1e-12, atol=1e-12)
        assert piece_state.steps == whole_state.steps


def test_forward_does_not_modify_given_state_and_clone_is_independent():
    stack = tiny_stack()
    h = torch.randn(1, 10, 8, dtype=torch.float64)
    _, st = stack(h)
    keep = st.clone()
    stack(h, st)
    for a, b in zip(st.ssm + st.conv, keep.ssm + keep.conv):
        assert torch.equal(a, b)
    c = st.clone()
    c.ssm[0].add_(1.0)
    assert not torch.equal(c.ssm[0], st.ssm[0])


def test_gamma_one_is_identity_and_smaller_gamma_changes_output():
    stack = tiny_stack()
    h = torch.randn(1, 20, 8, dtype=torch.float64)
    base, _ = stack(h)
    same, _ = stack(h, gamma=1.0)
    assert torch.equal(base, same)
    lower, _ = stack(h, gamma=0.5)
    assert (lower - base).abs().max() > 1e-6
    # gamma scales beta inside eps
    beta, k = torch.rand(4, 6, dtype=torch.float64), torch.randn(4, 3, dtype=torch.float64)
    torch.testing.assert_close(longhorn_eps(beta, k, 0.4), longhorn_eps(0.4 * beta, k))
    for bad in (0.0, -0.1, 1.5, math.nan):
        with pytest.raises(ValueError, match="gamma"):
            stack(h, gamma=bad)


def test_compile_failure_falls_back_to_eager(monkeypatch):
    def broken(*args):
        raise RuntimeError("no compiler")
    monkeypatch.setattr(torch, "compile", lambda fn, **options: broken)
    monkeypatch.setattr(lh, "_compiled_scan_block", CompiledOrEager(lh.scan_block, "the Longhorn scan"))
    x, k, q, eps, s0 = scan_inputs(T=20)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        y, s = longhorn_scan(x, k, q, eps, s0, ScanOptions("blockwise", 8, compile=True))
    assert any("running eagerly" in str(m.message) for m in w)
    y_ref, s_ref = reference_scan(x, k, q, eps, s0)
    torch.testing.assert_close(y, y_ref, rtol=1e-9, atol=1e-9)
    assert lh._compiled_scan_block.failed


def test_scan_runs_in_float32_under_bf16_autocast():
    stack = LonghornStack(d_model=8, n_layer=1, d_state=4)
    h = torch.randn(1, 12, 8)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out, st = stack(h)
    assert st.ssm[0].dtype == torch.float32 and torch.isfinite(out).all()


def test_scan_options_validation():
    with pytest.raises(ValueError, match="scan"):
        ScanOptions("parallel")
    with pytest.raises(ValueError, match="block"):
        ScanOptions("blockwise", 0)


@pytest.mark.skipif(not os.environ.get("ROBOSSM_TEST_COMPILE"),
                    reason="opt-in (ROBOSSM_TEST_COMPILE=1): torch.compile takes 5-40 s")
def test_compiled_path_equals_eager_float64():
    stack = tiny_stack(3)
    h = torch.randn(2, 45, 8, dtype=torch.float64, requires_grad=True)
    ref, st_ref = stack(h)
    g_ref = torch.autograd.grad(ref.sum(), h)[0]
    stack.set_runtime(compile=True, block=16)
    out, st = stack(h)
    g = torch.autograd.grad(out.sum(), h)[0]
    assert not lh._compiled_gated_scan_block.failed
    torch.testing.assert_close(out, ref, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(g, g_ref, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(st.ssm[1], st_ref.ssm[1], rtol=1e-9, atol=1e-9)


def test_time_major_conv_equals_conv1d():
    torch.manual_seed(0)
    conv = torch.nn.Conv1d(6, 6, 4, groups=6).double()
    x_pad = torch.randn(2, 3 + 11, 6, dtype=torch.float64)
    ref = conv(x_pad.transpose(1, 2)).transpose(1, 2)
    torch.testing.assert_close(lh.causal_depthwise_conv(x_pad, conv.weight, conv.bias), ref, rtol=1e-12, atol=1e-12)


@pytest.mark.skipif(not os.environ.get("ROBOSSM_TEST_COMPILE"),
                    reason="opt-in (ROBOSSM_TEST_COMPILE=1): torch.compile takes 5-40 s")
def test_compiled_step_equals_whole_sequence_float64():
    stack = tiny_stack(4)
    stack.set_runtime(scan="chunked")  # its final state is a slice of a longer tensor: odd strides at B == 1
    h = torch.randn(1, 12, 8, dtype=torch.float64)
    full, st_full = stack(h)
    stack.set_runtime(compile_step=True)
    with torch.no_grad():
        _, st = stack(h[:, :4])
        outs = []
        graphs = None
        for t in range(4, 12):
            st_prev = st
            out, st = stack(h[:, t:t + 1], st)
            outs.append(out)
            if t == 4:  # states from prefill and from steps must hit the same compiled graph: no recompiles
                graphs = dict(torch._dynamo.utils.counters["stats"])
        assert dict(torch._dynamo.utils.counters["stats"]) == graphs
    assert not stack.compiled_step.failed and stack.compiled_step.compiled is not None
    copy = deepcopy(stack)  # a copy with other weights steps with its own weights
    with torch.no_grad():
        copy.norm_f.weight.mul_(2.0)
        out2, _ = copy(h[:, 11:12], st_prev)
    torch.testing.assert_close(out2, 2.0 * outs[-1], rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(torch.cat(outs, 1), full[:, 4:], rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(st.ssm[1], st_full.ssm[1], rtol=1e-9, atol=1e-9)


def test_compiled_step_failure_falls_back_to_eager(monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("no compiler")
    monkeypatch.setattr(torch, "compile", lambda fn, **options: broken)
    stack = tiny_stack(5)
    h = torch.randn(1, 6, 8, dtype=torch.float64)
    full, _ = stack(h)
    stack.set_runtime(compile_step=True)
    with torch.no_grad(), warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        _, st = stack(h[:, :5])
        out, _ = stack(h[:, 5:], st)
    assert any("running eagerly" in str(m.message) for m in w) and stack.compiled_step.failed
    torch.testing.assert_close(out, full[:, 5:], rtol=1e-9, atol=1e-9)
