"""A fused CPU Longhorn scan: numba kernels for the whole-sequence recurrence and its backward.

The recurrence is the one :func:`robossm_ros.models.longhorn.longhorn_update` writes (per batch b, step t,
value channel i, state column j):

    eps_t[i]  = beta_t[i] / (1 + beta_t[i] * k_t.k_t)           (or eps given directly)
    s_t[i, j] = s_{t-1}[i, j] - s_{t-1}[i, j] * (eps_t[i] k_t[j]^2) + (eps_t[i] x_t[i]) k_t[j]
    y_t[i]    = sum_j s_t[i, j] q_t[j]

with x, beta, eps (B, T, d); k, q (B, T, m); s (B, d, m). Each value channel's state row is independent of
the others given (k, q, eps), so the forward runs one parallel task per (batch, group of ``GROUP`` value
channels), keeps that group's (m, GROUP) state in a small local array and never writes a (B, T, d, m) tensor.
With gradients it also stores the state every ``block`` steps; the backward walks each block in reverse time,
recomputing the block's states from the stored one (at most ``block`` live states per task), and runs the
adjoint recurrence

    g_t  = g_{t+1} (x) (1 - eps_{t+1} k_{t+1}^2)  +  dy_t (x) q_t          (the gradient reaching s_t)

from which dx, deps (then dbeta), dk, dq and ds0 follow per step. dk and dq are sums over value channels: each
task writes one (T, m) partial per channel group, (d / GROUP, B, T, m) in all (the size of x, not of the
states), and torch sums them.

The forward's arithmetic is written in the same order as :func:`longhorn_update` and compiled without
fast-math (no reassociation, no fused multiply-add contraction), so a step rounds as the torch step does
except for the order of the k.k and s q sums. The backward allows reassociation and contraction only (no
finite-math or other assumptions): its sums over value channels (dk, dq) then vectorise, which makes it about
twice as fast; gradients differ from autograd through the torch loop by rounding only (~1e-15 relative in
float64). float32 and float64 are supported; every intermediate stays in the input dtype.

Compilation: the kernels are ``numba.njit(parallel=True, cache=True)``. The first call per dtype compiles
(seconds) and writes numba's on-disk cache: next to this module (``__pycache__``), or, when that directory is
read-only, numba's per-user cache directory (``~/.cache/numba``); ``NUMBA_CACHE_DIR`` overrides both. Later
processes load the cache in a fraction of that; editing this file invalidates it. :func:`warm_up` does that
compile-or-load for both dtypes on tiny inputs, so a node can pay it at start-up, before it reports ready,
instead of in its first prefill.

Threads: each call runs on ``min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS)`` numba threads (one
for a call smaller than ``SERIAL_BELOW`` updates), so ``torch.set_num_threads`` governs this scan as it governs
the torch ops around it. As for those, on a machine whose cores another job keeps busy, 2 threads can be slower
than 1. numba's OpenMP layer shares the OpenMP runtime with torch, and a kernel launch could leave the runtime's
thread count at NUMBA_NUM_THREADS: each call puts torch's count back as it found it.
"""
from __future__ import annotations

import contextlib

import numpy as np
import torch

try:
    import numba
    from numba import prange
    _IMPORT_ERROR: Exception | None = None
except Exception as exc:  # noqa: BLE001 - numba missing or broken (e.g. built against another numpy)
    numba = None
    prange = range
    _IMPORT_ERROR = exc

BLOCK = 32
"""Default steps between stored states when gradients are needed (``ScanOptions.block`` in the model): the
backward recomputes at most this many states per task, and the forward keeps ceil(T / BLOCK) states of
(B, d, m). 32 and 64 ran equally fast."""

GROUP = 16
"""Value channels per parallel task: a (m, GROUP) state slab (1 KiB in float32 at m = 16) and, in the
backward, a (BLOCK, m, GROUP) block of recomputed states (32 KiB) stay in the core's L1/L2 cache. 8 and 32
ran slower (fewer vector lanes busy / more cache pressure)."""

DTYPES = (torch.float32, torch.float64)


def fused_available() -> bool:
    """Whether numba imported, i.e. whether :class:`LonghornFusedScan` can run."""
    return numba is not None


def unavailable_reason() -> str:
    """Why :func:`fused_available` is False ('' when it is True)."""
    return "" if _IMPORT_ERROR is None else f"numba is not importable ({_IMPORT_ERROR!r})"


def _jit(fn, fastmath=False):
    """``numba.njit(parallel=True, cache=True, nogil=True, fastmath=fastmath)``; ``fn`` itself without numba
    (never run then: :class:`LonghornFusedScan` checks :func:`fused_available` first)."""
    if numba is None:
        return fn
    return numba.njit(parallel=True, cache=True, nogil=True, fastmath=fastmath)(fn)


def _jit_reassoc(fn):
    """:func:`_jit` allowing reassociation and multiply-add contraction (nothing else of fast-math)."""
    return _jit(fn, {"reassoc", "contract"})


# ----------------------------------------------------------------------------- kernels
#
# Layout inside a task: the state slab is s[j, i] (m, n) for the task's n <= GROUP channels, so the innermost
# loop runs over channels (contiguous in x, eps, y) and the sums over j (y, and P, Q in the backward)
# accumulate per channel without a horizontal reduction. Scalars are built from the arrays' dtype (``one``):
# numba would widen a float32 expression with a Python literal to float64.


@_jit
def _forward_kernel(x, k, q, e, s0, from_beta, block, group, y, s_out, saved, save):
    """y (B, T, d) and s_out (B, d, m) from x, e (B, T, d), k, q (B, T, m), s0 (B, d, m); ``e`` is beta when
    ``from_beta`` (eps computed here), else eps. With ``save``, saved[b, c] (m, d) is the state before step
    c * block (saved has shape (B, ceil(T / block), m, d))."""
    B, T, d = x.shape
    m = k.shape[2]
    ngroups = (d + group - 1) // group
    for task in prange(B * ngroups):
        b = task // ngroups
        i0 = (task % ngroups) * group
        n = min(group, d - i0)
        one = np.ones(1, x.dtype)[0]
        s = np.empty((m, n), x.dtype)
        for j in range(m):
            for i in range(n):
                s[j, i] = s0[b, i0 + i, j]
        k2 = np.empty(m, x.dtype)
        eps = np.empty(n, x.dtype)
        ex = np.empty(n, x.dtype)
        acc = np.empty(n, x.dtype)
        for t in range(T):
            if save and t % block == 0:
                c = t // block
                for j in range(m):
                    for i in range(n):
                        saved[b, c, j, i0 + i] = s[j, i]
            kk = one - one
            for j in range(m):
                k2[j] = k[b, t, j] * k[b, t, j]
                kk += k2[j]
            for i in range(n):
                ei = e[b, t, i0 + i]
                if from_beta:
                    ei = ei / (one + ei * kk)
                eps[i] = ei
                ex[i] = ei * x[b, t, i0 + i]
                acc[i] = one - one
            for j in range(m):
                kj = k[b, t, j]
                qj = q[b, t, j]
                k2j = k2[j]
                for i in range(n):
                    sv = s[j, i]
                    sv = sv - sv * (eps[i] * k2j) + ex[i] * kj
                    s[j, i] = sv
                    acc[i] += sv * qj
            for i in range(n):
                y[b, t, i0 + i] = acc[i]
        for j in range(m):
            for i in range(n):
                s_out[b, i0 + i, j] = s[j, i]


@_jit_reassoc
def _backward_kernel(x, k, q, e, saved, dy, ds_out, from_beta, block, group, dx, de, ds0, dk_part, dq_part):
    """The adjoint of :func:`_forward_kernel` (run with ``save``) for upstream gradients dy (B, T, d) and
    ds_out (B, d, m). Writes dx, de (B, T, d) (de is dbeta when ``from_beta``, else deps), ds0 (B, d, m), and
    per channel group the partial sums dk_part, dq_part (ceil(d / group), B, T, m) of dk, dq."""
    B, T, d = x.shape
    m = k.shape[2]
    ngroups = (d + group - 1) // group
    nblocks = (T + block - 1) // block
    for task in prange(B * ngroups):
        b = task // ngroups
        gi = task % ngroups
        i0 = gi * group
        n = min(group, d - i0)
        one = np.ones(1, x.dtype)[0]
        zero = one - one
        two = one + one
        g = np.empty((m, n), x.dtype)  # gradient reaching the state after the current step
        for j in range(m):
            for i in range(n):
                g[j, i] = ds_out[b, i0 + i, j]
        s = np.empty((m, n), x.dtype)
        states = np.empty((block, m, n), x.dtype)  # states[t - t0]: the state before step t
        k2 = np.empty(m, x.dtype)
        eps = np.empty(n, x.dtype)
        ex = np.empty(n, x.dtype)
        r = np.empty(n, x.dtype)
        dyv = np.empty(n, x.dtype)
        P = np.empty(n, x.dtype)  # sum_j g k_j
        Q = np.empty(n, x.dtype)  # sum_j g s_prev k_j^2
        for c in range(nblocks - 1, -1, -1):
            t0 = c * block
            t1 = min(T, t0 + block)
            for j in range(m):
                for i in range(n):
                    s[j, i] = saved[b, c, j, i0 + i]
            for t in range(t0, t1):  # recompute the block's states
                kk = zero
                for j in range(m):
                    k2[j] = k[b, t, j] * k[b, t, j]
                    kk += k2[j]
                for i in range(n):
                    ei = e[b, t, i0 + i]
                    if from_beta:
                        ei = ei / (one + ei * kk)
                    eps[i] = ei
                    ex[i] = ei * x[b, t, i0 + i]
                for j in range(m):
                    kj = k[b, t, j]
                    k2j = k2[j]
                    for i in range(n):
                        sv = s[j, i]
                        states[t - t0, j, i] = sv
                        s[j, i] = sv - sv * (eps[i] * k2j) + ex[i] * kj
            for t in range(t1 - 1, t0 - 1, -1):  # the adjoint, in reverse time
                kk = zero
                for j in range(m):
                    k2[j] = k[b, t, j] * k[b, t, j]
                    kk += k2[j]
                for i in range(n):
                    bi = e[b, t, i0 + i]
                    ei = bi
                    if from_beta:
                        r[i] = one / (one + bi * kk)
                        ei = bi / (one + bi * kk)
                    eps[i] = ei
                    ex[i] = ei * x[b, t, i0 + i]
                    dyv[i] = dy[b, t, i0 + i]
                    P[i] = zero
                    Q[i] = zero
                for j in range(m):
                    kj = k[b, t, j]
                    qj = q[b, t, j]
                    k2j = k2[j]
                    dq_j = zero
                    dk_ex = zero  # sum_i g ex_i
                    dk_se = zero  # sum_i g s_prev eps_i
                    for i in range(n):
                        sp = states[t - t0, j, i]
                        w = eps[i] * k2j
                        st = sp - sp * w + ex[i] * kj
                        dq_j += dyv[i] * st
                        gg = g[j, i] + dyv[i] * qj
                        P[i] += gg * kj
                        gs = gg * sp
                        Q[i] += gs * k2j
                        dk_ex += gg * ex[i]
                        dk_se += gs * eps[i]
                        g[j, i] = gg - gg * w
                    dq_part[gi, b, t, j] = dq_j
                    dk_part[gi, b, t, j] = dk_ex - two * kj * dk_se
                dkk = zero
                for i in range(n):
                    dx[b, t, i0 + i] = eps[i] * P[i]
                    dei = x[b, t, i0 + i] * P[i] - Q[i]
                    if from_beta:  # eps = beta r, r = 1 / (1 + beta k.k): deps/dbeta = r^2, deps/d(k.k) = -eps^2
                        de[b, t, i0 + i] = dei * r[i] * r[i]
                        dkk -= dei * eps[i] * eps[i]
                    else:
                        de[b, t, i0 + i] = dei
                if from_beta:
                    for j in range(m):
                        dk_part[gi, b, t, j] += two * k[b, t, j] * dkk
        for j in range(m):
            for i in range(n):
                ds0[b, i0 + i, j] = g[j, i]


# ----------------------------------------------------------------------------- torch glue


SERIAL_BELOW = 1 << 18
"""Calls with fewer state updates than this (B * T * d * m) run on one thread: waking a second one costs
more than such a call's whole work."""


def threads_for(B: int, T: int, d: int, m: int) -> int:
    """Numba threads a call of these sizes runs on: ``min(torch.get_num_threads(), NUMBA_NUM_THREADS, tasks)``
    with tasks = B * ceil(d / GROUP), or 1 for a call smaller than SERIAL_BELOW updates."""
    if numba is None:
        raise RuntimeError(f"the fused Longhorn scan needs numba: {unavailable_reason()}")
    if B * T * d * m < SERIAL_BELOW:
        return 1
    return max(1, min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS, B * ((d + GROUP - 1) // GROUP)))


@contextlib.contextmanager
def _threads(x: torch.Tensor, m: int):
    """Run the kernel inside on :func:`threads_for` numba threads (x (B, T, d), m state columns), and leave
    torch's thread count as it was: a launch could set the shared OpenMP runtime's count to NUMBA_NUM_THREADS
    (a policy_node that asked torch for 1 thread stepped on 2 after its first prefill)."""
    before = torch.get_num_threads()
    numba.set_num_threads(threads_for(*x.shape, m))
    try:
        yield
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)


def _check(x, k, q, e, s0) -> None:
    if not fused_available():
        raise RuntimeError(f"the fused Longhorn scan needs numba: {unavailable_reason()}")
    if x.dim() != 3 or k.dim() != 3 or q.dim() != 3 or e.dim() != 3 or s0.dim() != 3:
        raise ValueError("fused scan expects x, beta/eps (B, T, d), k, q (B, T, m), s0 (B, d, m); got "
                         f"{[tuple(t.shape) for t in (x, k, q, e, s0)]}")
    B, T, d = x.shape
    m = k.shape[2]
    want = {"x": (B, T, d), "eps/beta": (B, T, d), "k": (B, T, m), "q": (B, T, m), "s0": (B, d, m)}
    for (name, shape), t in zip(want.items(), (x, e, k, q, s0)):
        if tuple(t.shape) != shape:
            raise ValueError(f"fused scan: {name} should have shape {shape} (from x {tuple(x.shape)} and k "
                             f"{tuple(k.shape)}), got {tuple(t.shape)}")
    dtypes = {t.dtype for t in (x, k, q, e, s0)}
    if len(dtypes) != 1 or x.dtype not in DTYPES:
        raise TypeError(f"fused scan expects all inputs in one of {DTYPES}, got {[t.dtype for t in (x, k, q, e, s0)]}")
    if any(t.device.type != "cpu" for t in (x, k, q, e, s0)):
        raise ValueError(f"fused scan runs on CPU tensors only, got {[str(t.device) for t in (x, k, q, e, s0)]}")


class LonghornFusedScan(torch.autograd.Function):
    """(y, s_T) = scan(x, k, q, e, s0) with the numba kernels; ``e`` is beta (eps computed inside, gradient to
    beta) when ``from_beta``, else eps. Shapes: x, e (B, T, d); k, q (B, T, m); s0 (B, d, m); y (B, T, d)
    without the D x skip; s_T (B, d, m). Differentiable in x, k, q, e and s0. ``save``: keep the block states
    for a backward (the caller's grad mode: inside ``forward`` autograd has already switched it off, and
    ``needs_input_grad`` is set even under ``no_grad``)."""

    @staticmethod
    def forward(ctx, x, k, q, e, s0, from_beta: bool, block: int, save: bool):
        _check(x, k, q, e, s0)
        if block < 1:
            raise ValueError(f"fused scan: block must be >= 1, got {block}")
        B, T, d = x.shape
        m = k.shape[2]
        save = bool(save) and any(ctx.needs_input_grad[:5])
        ins = [t.detach().contiguous() for t in (x, k, q, e, s0)]
        y = x.new_empty(B, T, d)
        s_out = x.new_empty(B, d, m)
        saved = x.new_empty(B, (T + block - 1) // block if save else 0, m, d)
        with _threads(x, m):
            _forward_kernel(*(t.numpy() for t in ins), bool(from_beta), int(block), GROUP, y.numpy(), s_out.numpy(),
                            saved.numpy(), save)
        if save:
            ctx.save_for_backward(*ins, saved)
            ctx.from_beta, ctx.block = bool(from_beta), int(block)
        return y, s_out

    @staticmethod
    def backward(ctx, dy, ds_out):
        x, k, q, e, s0, saved = ctx.saved_tensors
        B, T, d = x.shape
        m = k.shape[2]
        dy = torch.zeros_like(x) if dy is None else dy.to(x.dtype).contiguous()
        ds_out = torch.zeros_like(s0) if ds_out is None else ds_out.to(x.dtype).contiguous()
        ngroups = (d + GROUP - 1) // GROUP
        dx, de, ds0 = torch.empty_like(x), torch.empty_like(e), torch.empty_like(s0)
        dk_part = x.new_empty(ngroups, B, T, m)
        dq_part = x.new_empty(ngroups, B, T, m)
        with _threads(x, m):
            _backward_kernel(*(t.numpy() for t in (x, k, q, e, saved, dy, ds_out)), ctx.from_beta, ctx.block, GROUP,
                             dx.numpy(), de.numpy(), ds0.numpy(), dk_part.numpy(), dq_part.numpy())
        dk, dq = dk_part.sum(0), dq_part.sum(0)
        need = ctx.needs_input_grad
        return (dx if need[0] else None, dk if need[1] else None, dq if need[2] else None,
                de if need[3] else None, ds0 if need[4] else None, None, None, None)


def fused_scan(x: torch.Tensor, k: torch.Tensor, q: torch.Tensor, e: torch.Tensor, s0: torch.Tensor,
               from_beta: bool = True, block: int = BLOCK) -> tuple[torch.Tensor, torch.Tensor]:
    """The Longhorn recurrence over a whole sequence with the fused kernels (autograd-aware).

    Args:
        x: (B, T, d) values; k, q: (B, T, m) keys and queries; s0: (B, d, m) initial state.
        e: (B, T, d) beta' = gamma * beta when ``from_beta`` (eps = beta' / (1 + beta' k.k) is then computed in
            the kernel and the gradient flows to beta'), else eps itself.
        block: steps between the states kept for the backward.

    Returns:
        (y, s_T): y (B, T, d) = s_t q_t without the D x skip, and the final state (B, d, m).
    """
    save = torch.is_grad_enabled() and any(t.requires_grad for t in (x, k, q, e, s0))
    return LonghornFusedScan.apply(x, k, q, e, s0, from_beta, block, save)


def warm_up() -> bool:
    """Compile (first time) or load from numba's on-disk cache the forward and backward kernels for float32 and
    float64, on tiny inputs. Call before latency matters (node start-up, before a timed prefill).

    Returns:
        True when the kernels are ready; False when numba is not available (nothing to warm up).
    """
    if not fused_available():
        return False
    g = torch.Generator().manual_seed(0)
    with torch.inference_mode(False), torch.enable_grad():  # the backward too, whatever mode the caller is in
        for dtype in DTYPES:
            B, T, d, m = 1, 3, 2, 2
            x, k, q = (torch.randn(B, T, n, generator=g, dtype=dtype, requires_grad=True) for n in (d, m, m))
            beta = torch.rand(B, T, d, generator=g, dtype=dtype).requires_grad_()
            s0 = torch.zeros(B, d, m, dtype=dtype, requires_grad=True)
            for from_beta in (True, False):
                y, s = fused_scan(x, k, q, beta, s0, from_beta, 2)
                (y.sum() + s.sum()).backward()
            with torch.no_grad():
                fused_scan(x, k, q, beta, s0, True, 2)
    return True
