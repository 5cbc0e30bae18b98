"""Longhorn: the state-space backbone of RoboSSM, built bottom-up.

The recurrence (Longhorn, Liu et al. 2024; per step, value x_t in R^d, key k_t and query q_t in R^m):

    beta'_t = gamma * sigmoid(dt_proj(dt_low_t))                       (test-time beta-scaling, gamma in (0, 1])
    eps_t   = beta'_t / (1 + beta'_t * k_t.k_t)                        (d,)
    s_t     = (1 - eps_t (x) k_t^2) * s_{t-1} + (eps_t * x_t) (x) k_t   (d, m)
    y_t     = s_t q_t + D * x_t

The paper's equation for the input term omits x_t; the reference implementation multiplies by it, and so
do we. :func:`longhorn_eps` and :func:`longhorn_terms` are the only torch code that writes the discretisation
and :func:`longhorn_update` the only torch code that applies it; the blockwise and chunked whole-sequence paths
and the O(1) control step all call them. The fused scan (:mod:`robossm_ros.models.longhorn_fused`) restates
the same update, in the same operation order, as numba kernels; the tests hold it equal to a
:func:`longhorn_update` loop (1e-10 in float64) and check its gradients with gradcheck.

Whole-sequence path (training, prompt prefill; ``ScanOptions.scan``). Three implementations, timed side by
side by ``robossm bench scan``: the fused numba kernels keep each (group of value channels x m) state slab in
registers / L1 and never write a (T, d, m) tensor, and on a CPU run several times faster than the others in
prefill and training alike; the blockwise loop (blocks of 32 unrolled steps) makes several torch passes over a
(B, d, m) state per step; the log-space chunked scan makes ~11 passes over (T, d, m) tensors (memory-bound on a
CPU; it may win on a GPU). The fused scan therefore is the default where numba imports (``default_scan``), with
"blockwise" the fallback and reference and "chunked" an option; CPU float32/float64 only (other devices and
dtypes take the blockwise path). All three keep one state per block / chunk for the backward, not one per step,
so their peak memory is close. ``compile=True`` compiles the blockwise block with torch.compile (it does not
apply to the fused scan). numba compiles the fused kernels on first use (seconds per process without a cache)
and caches them on disk: call :func:`warm_up_fused` at start-up.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.checkpoint import checkpoint

from robossm_ros.models.compiled import CompiledOrEager
from robossm_ros.models.linear import Linear
from robossm_ros.models.longhorn_fused import fused_available, fused_scan, unavailable_reason
from robossm_ros.models.longhorn_fused import warm_up as warm_up_fused  # noqa: F401 - re-exported

SCANS = ("fused", "blockwise", "chunked")

# A chunk whose most negative cumulative log-decay is below this is redone in float64: in float32
# exp(-L) overflows float32 past ~88 (one dominant key coordinate gets there within a chunk); 80 leaves
# headroom for the input term's magnitude.
_LOG_DECAY_FLOOR_F32 = -80.0
# Beyond this even float64 overflows; such chunks are run step by step instead.
_LOG_DECAY_FLOOR_F64 = -650.0


# ----------------------------------------------------------------------------- the recurrence


def longhorn_eps(beta: torch.Tensor, k: torch.Tensor, gamma: float = 1.0) -> torch.Tensor:
    """The step size of the online-learning update, eps = beta' / (1 + beta' k.k), beta' = gamma beta.

    Args:
        beta: (..., d) in (0, 1), the sigmoid of the dt head.
        k: (..., m) keys.
        gamma: test-time beta-scaling in (0, 1]; 1 is the trained model.

    Returns:
        (..., d) eps; eps_i k_j^2 < 1, so every decay 1 - eps_i k_j^2 lies in (0, 1].
    """
    if gamma != 1.0:
        beta = beta * gamma
    return beta / (1.0 + beta * (k * k).sum(-1, keepdim=True))


def longhorn_terms(x: torch.Tensor, k: torch.Tensor, eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The coefficients of one update s' = (1 - w) * s + b: the forgetting w = eps (x) k^2 (in [0, 1)) and the
    write b = (eps x) (x) k. Shared by the step-wise update and the log-space closed form.

    Args: x, eps (..., d); k (..., m). Returns: (w, b), each (..., d, m).
    """
    return eps.unsqueeze(-1) * (k * k).unsqueeze(-2), (eps * x).unsqueeze(-1) * k.unsqueeze(-2)


def longhorn_update(s: torch.Tensor, x: torch.Tensor, k: torch.Tensor, q: torch.Tensor,
                    eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """One Longhorn step: s' = (1 - eps (x) k^2) * s + (eps x) (x) k and y = s' q (without the D x skip).

    Args:
        s: (B, d, m) state before the step.
        x: (B, d) value; k, q: (B, m) key and query; eps: (B, d) from :func:`longhorn_eps`.

    Returns:
        (s', y) with s' (B, d, m) and y (B, d). ``s`` is not modified.
    """
    w, b = longhorn_terms(x, k, eps)
    s = s - s * w + b
    return s, (s * q.unsqueeze(-2)).sum(-1)


def scan_block(s: torch.Tensor, x: torch.Tensor, k: torch.Tensor, q: torch.Tensor,
               eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Run :func:`longhorn_update` over a block of steps.

    Iterates with ``unbind`` rather than ``x[:, t]``: indexing inside the loop makes the backward
    O(T^2) (every step's slice keeps a view of the whole tensor for backward).

    Args:
        s: (B, d, m) state; x, eps: (B, L, d); k, q: (B, L, m).

    Returns:
        (y, s_L) with y (B, L, d) and the state after the last step.
    """
    ys = []
    for x_t, k_t, q_t, e_t in zip(x.unbind(1), k.unbind(1), q.unbind(1), eps.unbind(1)):
        s, y_t = longhorn_update(s, x_t, k_t, q_t, e_t)
        ys.append(y_t)
    return torch.stack(ys, 1), s


def _chunk_logspace(s: torch.Tensor, x: torch.Tensor, k: torch.Tensor, q: torch.Tensor,
                    eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """One chunk of the closed form s_t = A_t (s_0 + sum_{tau<=t} b_tau / A_tau), A_t = prod (1 - w).

    w and b are :func:`longhorn_terms`, the coefficients of :func:`longhorn_update`; the products are
    cumulative sums of log(1 - w). exp(-log A) overflows when a chunk decays a lot, so such a chunk is redone
    in float64, or step by step if even that would overflow.
    """
    w, b = longhorn_terms(x, k, eps)  # (B, L, d, m) each
    log_A = torch.log1p(-w).cumsum(1)
    low = float(log_A[:, -1].detach().min()) if log_A.numel() else 0.0
    if low < _LOG_DECAY_FLOOR_F64:
        return scan_block(s, x, k, q, eps)
    if low < _LOG_DECAY_FLOOR_F32 and s.dtype != torch.float64:
        y, s_L = _chunk_logspace(*(t.double() for t in (s, x, k, q, eps)))
        return y.to(x.dtype), s_L.to(s.dtype)
    states = torch.exp(log_A) * (s.unsqueeze(1) + (b * torch.exp(-log_A)).cumsum(1))  # (B, L, d, m)
    return (states * q.unsqueeze(-2)).sum(-1), states[:, -1]


def gated_scan_block(s: torch.Tensor, x: torch.Tensor, k: torch.Tensor, q: torch.Tensor, beta: torch.Tensor,
                     z: torch.Tensor, D: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The mixer's core over a block, as one compilable unit: eps from beta, the recurrence, the D x skip and
    the SiLU(z) gate. Fusing the element-wise work around the scan saves ~5 passes over (B, T, d_inner).

    Args: s (B, d, m); x, beta, z (B, L, d); k, q (B, L, m); D (d,). Returns ((y + D x) * SiLU(z), s_L).
    """
    y, s = scan_block(s, x, k, q, longhorn_eps(beta, k))
    return (y + D * x) * F.silu(z), s


# The blockwise paths' compiled blocks (``ScanOptions.compile``): fixed shapes, as every block has the same
# length. These functions hold no weights, so one compiled copy each serves every stack in the process.
_compiled_scan_block = CompiledOrEager(scan_block, "the Longhorn scan", dynamic=False, fullgraph=True)
_compiled_gated_scan_block = CompiledOrEager(gated_scan_block, "the Longhorn scan", dynamic=False, fullgraph=True)


def default_scan() -> str:
    """The default whole-sequence implementation: 'fused' where numba imports, else 'blockwise'."""
    return "fused" if fused_available() else "blockwise"


@dataclass
class ScanOptions:
    """How the whole-sequence path runs (runtime settings: they do not change the result)."""

    scan: str = field(default_factory=default_scan)
    """'fused' (the numba kernels of :mod:`longhorn_fused`, forward and backward; the default where numba
    imports), 'blockwise' (loop over blocks of unrolled torch steps; the default without numba, and the
    reference) or 'chunked' (log-space closed form per chunk). 'fused' runs CPU float32/float64 tensors;
    others (a GPU, another dtype) take the blockwise path."""
    block: int = 32
    """Steps per block / chunk: the states the backward keeps are one per block (fused and blockwise).
    32 keeps a compiled block's code small and the checkpointed backward to 32 live states; the chunked scan
    is memory-bound, so it prefers 16."""
    compile: bool = False
    """torch.compile the blockwise block (5-40 s on first use per shape; no effect on 'fused' or 'chunked').
    Off by default so tests and short runs never wait for the compiler; falls back to eager with a warning if
    compilation fails."""

    compile_step: bool = False
    """torch.compile the one-step (control) update of the whole stack: a faster control step. Its first step
    compiles (tens of seconds), so warm it up before a control loop; off by default, falls back to eager with a
    warning if compilation fails."""

    def __post_init__(self):
        if self.scan not in SCANS:
            raise ValueError(f"ScanOptions.scan must be one of {SCANS}, got {self.scan!r}")
        if self.scan == "fused" and not fused_available():
            raise ValueError(f"ScanOptions.scan='fused' needs numba ({unavailable_reason()}); "
                             "use 'blockwise' or install numba")
        if self.block < 1:
            raise ValueError(f"ScanOptions.block must be >= 1, got {self.block}")


def _fused_applies(opts: ScanOptions, *tensors: torch.Tensor) -> bool:
    """Whether the whole-sequence call takes the fused kernels: asked for, and CPU tensors of one dtype that
    the kernels compile for (float32 / float64)."""
    if opts.scan != "fused":
        return False
    dt = tensors[0].dtype
    return (dt in (torch.float32, torch.float64)
            and all(t.device.type == "cpu" and t.dtype == dt for t in tensors))


def _direct(fn, *args):
    return fn(*args)


def _checkpointed(fn, *args):
    return checkpoint(fn, *args, use_reentrant=False)


def _run_blocks(fn, s0: torch.Tensor, seqs: tuple, consts: tuple, opts: ScanOptions,
                compiled: CompiledOrEager | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Apply ``fn(s, *blocks_of_seqs, *consts) -> (y, s)`` block after block along time; through
    ``compiled`` (the compiled ``fn``) with ``opts.compile``.

    With gradients, each block is checkpointed: the backward keeps the block's input state only and
    recomputes the ``block`` states inside it (a per-step tape takes 17.9 GB at T=4096, batch 4, d 1024).
    """
    T, L = seqs[0].shape[1], opts.block
    use_compiled = opts.compile and compiled is not None and not compiled.failed
    if use_compiled and T % L:  # pad to whole blocks: a zero step (beta = eps = 0, x = 0) changes nothing
        seqs = tuple(F.pad(t, (0, 0, 0, (-T) % L)) for t in seqs)
    grad = torch.is_grad_enabled() and any(t.requires_grad for t in (s0, *seqs, *consts))
    call = _checkpointed if grad else _direct
    s, ys = s0, []
    for blocks in zip(*(t.split(L, 1) for t in seqs)):
        y, s = compiled(s, *blocks, *consts, call=call) if use_compiled else call(fn, s, *blocks, *consts)
        ys.append(y)
    return torch.cat(ys, 1)[:, :T], s


def longhorn_scan(x: torch.Tensor, k: torch.Tensor, q: torch.Tensor, eps: torch.Tensor, s0: torch.Tensor,
                  opts: ScanOptions | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Run the recurrence over a whole sequence from state ``s0``.

    Args:
        x, eps: (B, T, d); k, q: (B, T, m); s0: (B, d, m).
        opts: implementation choice; the result is the same up to rounding.

    Returns:
        (y, s_T): y (B, T, d) without the D x skip, and the final state (B, d, m).
    """
    opts = opts or ScanOptions()
    if x.shape[1] == 1:  # the control step: one update, no block machinery
        s, y = longhorn_update(s0, x[:, 0], k[:, 0], q[:, 0], eps[:, 0])
        return y.unsqueeze(1), s
    if _fused_applies(opts, x, k, q, eps, s0):
        return fused_scan(x, k, q, eps, s0, from_beta=False, block=opts.block)
    if opts.scan == "chunked":
        return _run_blocks(_chunk_logspace, s0, (x, k, q, eps), (), opts)
    return _run_blocks(scan_block, s0, (x, k, q, eps), (), opts, _compiled_scan_block)


def longhorn_core(x: torch.Tensor, k: torch.Tensor, q: torch.Tensor, beta: torch.Tensor, z: torch.Tensor,
                  D: torch.Tensor, s0: torch.Tensor, gamma: float = 1.0,
                  opts: ScanOptions | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """What the mixer computes after its projections: (scan(x, k, q, eps(gamma beta)) + D x) * SiLU(z).

    Args: x, beta, z (B, T, d); k, q (B, T, m); D (d,); s0 (B, d, m); gamma in (0, 1].
    Returns: (gated output (B, T, d), final state (B, d, m)).
    """
    opts = opts or ScanOptions()
    if gamma != 1.0:
        beta = beta * gamma
    if x.shape[1] == 1 or opts.scan == "chunked":
        y, s = longhorn_scan(x, k, q, longhorn_eps(beta, k), s0, opts)
        return (y + D * x) * F.silu(z), s
    if _fused_applies(opts, x, k, q, beta, s0):  # eps = beta / (1 + beta k.k) inside the kernel
        y, s = fused_scan(x, k, q, beta, s0, from_beta=True, block=opts.block)
        return (y + D * x) * F.silu(z), s
    return _run_blocks(gated_scan_block, s0, (x, k, q, beta, z), (D,), opts, _compiled_gated_scan_block)


# ----------------------------------------------------------------------------- the block


def causal_depthwise_conv(x_pad: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """Depthwise causal conv over time, time-major, as a sum of d_conv shifted products.

    Equals ``F.conv1d`` with ``groups=d`` on the transposed input, but stays in the (B, T, d) layout the
    projections use: the two transposes around oneDNN's conv cost more than the conv itself, and for one
    control step oneDNN's fixed cost per call is a sizeable part of the whole step.

    Args: x_pad (B, d_conv - 1 + T, d), the d_conv - 1 previous inputs then this call's; weight (d, 1, d_conv);
        bias (d,). Returns: (B, T, d).
    """
    w = weight[:, 0, :].to(x_pad.dtype)  # (d, d_conv)
    K = w.shape[1]
    T = x_pad.shape[1] - K + 1
    y = torch.addcmul(bias.to(x_pad.dtype), x_pad[:, :T], w[:, 0])
    for j in range(1, K):
        y = torch.addcmul(y, x_pad[:, j:j + T], w[:, j])
    return y


def _standard_strides(t: torch.Tensor) -> torch.Tensor:
    """``t`` if it has the row-major strides of its shape (size-1 dims included), else such a copy."""
    want, acc = [], 1
    for n in reversed(t.shape):
        want.append(acc)
        acc *= n
    return t if t.stride() == tuple(reversed(want)) else t.clone(memory_format=torch.contiguous_format)


@dataclass
class LonghornState:
    """Recurrent state of a Longhorn stack: per layer, the last d_conv-1 conv inputs and the SSM state."""

    conv: list[torch.Tensor] = field(default_factory=list)  # n_layer x (B, d_conv - 1, d_inner)
    ssm: list[torch.Tensor] = field(default_factory=list)  # n_layer x (B, d_inner, d_state)
    steps: int = 0
    """Time steps consumed so far."""

    def clone(self) -> "LonghornState":
        """A deep copy (n_layer x d_inner x (d_state + d_conv - 1) numbers: 0.3 MB at the paper size)."""
        return LonghornState([c.clone() for c in self.conv], [s.clone() for s in self.ssm], self.steps)


class LonghornMixer(nn.Module):
    """The Mamba-style Longhorn mixer: in_proj -> (x, z); causal depthwise conv + SiLU on x;
    x_proj -> (dt_low, k, q); beta = sigmoid(dt_proj(dt_low)); scan; + D x; gate SiLU(z); out_proj."""

    def __init__(self, d_model: int, d_state: int = 16, expand: int = 2, d_conv: int = 4, dt_rank: int = 0):
        super().__init__()
        self.d_inner = expand * d_model
        self.d_state, self.d_conv = d_state, d_conv
        self.dt_rank = dt_rank or math.ceil(d_model / 16)  # Mamba's default rank for the dt head
        self.in_proj = Linear(d_model, 2 * self.d_inner, bias=False)
        self.conv1d = nn.Conv1d(self.d_inner, self.d_inner, d_conv, groups=self.d_inner, bias=True)
        self.x_proj = Linear(self.d_inner, self.dt_rank + 2 * d_state, bias=False)
        self.dt_proj = Linear(self.dt_rank, self.d_inner, bias=True)
        self.D = nn.Parameter(torch.ones(self.d_inner))
        self.out_proj = Linear(self.d_inner, d_model, bias=False)
        with torch.no_grad():
            # As Mamba's dt init, but for a sigmoid: initial beta log-uniform in [1e-3, 1e-1], i.e. slow
            # writes and a long memory at the start of training.
            beta0 = torch.exp(torch.empty(self.d_inner).uniform_(math.log(1e-3), math.log(1e-1)))
            self.dt_proj.bias.copy_(torch.log(beta0) - torch.log1p(-beta0))

    def initial_state(self, batch: int, device=None, dtype=None) -> tuple[torch.Tensor, torch.Tensor]:
        p = self.in_proj.weight
        device, dtype = device or p.device, dtype or p.dtype
        return (torch.zeros(batch, self.d_conv - 1, self.d_inner, device=device, dtype=dtype),
                torch.zeros(batch, self.d_inner, self.d_state, device=device, dtype=dtype))

    def forward(self, h: torch.Tensor, conv_state: torch.Tensor, ssm_state: torch.Tensor, gamma: float = 1.0,
                opts: ScanOptions | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Args: h (B, T, d_model), T >= 1; states from :meth:`initial_state` or a previous call.
        Returns: (out (B, T, d_model), conv_state, ssm_state) after the T steps; inputs are not modified."""
        B, T, _ = h.shape
        x, z = self.in_proj(h).chunk(2, dim=-1)  # (B, T, d_inner) each
        # Causal depthwise conv: prepend the last d_conv-1 inputs (zeros at the start of a sequence).
        x_pad = torch.cat([conv_state.to(x.dtype), x], dim=1)  # (B, d_conv-1+T, d_inner)
        # own copy, not a view, with standard strides (a view of x_pad keeps x_pad's when B == 1)
        new_conv = x_pad[:, -(self.d_conv - 1):].to(conv_state.dtype).clone(memory_format=torch.contiguous_format)
        x = F.silu(causal_depthwise_conv(x_pad, self.conv1d.weight, self.conv1d.bias))  # (B, T, d_inner)
        dt_low, k, q = self.x_proj(x).split([self.dt_rank, self.d_state, self.d_state], dim=-1)
        beta = torch.sigmoid(self.dt_proj(dt_low))  # (B, T, d_inner)
        # eps, the scan, the D skip and the gate run in (at least) float32 even under bf16 autocast: a product
        # of T decays is what low precision gets wrong.
        sdt = torch.promote_types(ssm_state.dtype, torch.float32)
        args = (*(t.to(sdt) for t in (x, k, q, beta, z, self.D)), ssm_state.to(sdt), gamma, opts)
        if torch.is_autocast_enabled(h.device.type):
            with torch.autocast(device_type=h.device.type, enabled=False):
                y, ssm_state = longhorn_core(*args)
        else:  # skip the context (~3 us per layer per step) when there is no autocast to switch off
            y, ssm_state = longhorn_core(*args)
        return self.out_proj(y.to(z.dtype)), new_conv, ssm_state

    def step(self, h: torch.Tensor, conv_state: torch.Tensor, ssm_state: torch.Tensor,
             gamma: float = 1.0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """:meth:`forward` for one time step at inference (no autograd, no autocast, one dtype >= float32
        throughout): the same maths in fewer ops. A control step is ~30 tiny kernels per layer, each costing
        more in dispatch than in arithmetic, so this drops the time axis, the no-op dtype casts and the
        per-tap conv loop. The recurrence itself is still :func:`longhorn_eps` / :func:`longhorn_update`.

        Args: h (B, d_model); conv_state (B, d_conv-1, d_inner); ssm_state (B, d_inner, d_state).
        Returns: (out (B, d_model), conv_state, ssm_state) after the step; the given states are not modified.
        """
        d, R, m = self.d_inner, self.dt_rank, self.d_state
        xz = F.linear(h, self.in_proj.weight)  # (B, 2 d_inner): x then z
        x_pad = torch.cat([conv_state, xz[:, None, :d]], dim=1)  # (B, d_conv, d_inner), a new tensor
        # Causal conv over the window: sum_j w[:, j] * x_pad[:, j] + bias, one product and one reduction.
        x = torch.sum(x_pad * self.conv1d.weight[:, 0, :].t(), dim=1).add_(self.conv1d.bias)
        x = F.silu(x, inplace=True)  # (B, d_inner)
        dt_low, k, q = F.linear(x, self.x_proj.weight).split([R, m, m], dim=-1)
        beta = torch.sigmoid(F.linear(dt_low, self.dt_proj.weight, self.dt_proj.bias))  # (B, d_inner)
        s, y = longhorn_update(ssm_state, x, k, q, longhorn_eps(beta, k, gamma))
        y = torch.addcmul(y, self.D, x).mul_(F.silu(xz[:, d:]))  # (y + D x) * SiLU(z)
        # A copy with the standard strides, like every other state: with compile_step a state of other
        # strides (e.g. the x_pad[:, 1:] view) fails the compiled graph's guards and recompiles mid-rollout.
        new_conv = x_pad[:, 1:].clone(memory_format=torch.contiguous_format)  # (B, d_conv-1, d_inner)
        return F.linear(y, self.out_proj.weight), new_conv, s


INFERENCE_CHUNK = 1024
"""Steps per call when a long sequence runs without gradients (a prompt prefill): 1024 was fastest of 512-4096
on a 6,400-step prefill (2026-12-24)."""


class LonghornStack(nn.Module):
    """n_layer pre-norm residual Longhorn blocks (h += mixer(RMSNorm(h))) and a final RMSNorm."""

    def __init__(self, d_model: int, n_layer: int, d_state: int = 16, expand: int = 2, d_conv: int = 4,
                 dt_rank: int = 0):
        super().__init__()
        self.norms = nn.ModuleList(nn.RMSNorm(d_model, eps=1e-5) for _ in range(n_layer))
        self.mixers = nn.ModuleList(LonghornMixer(d_model, d_state, expand, d_conv, dt_rank)
                                    for _ in range(n_layer))
        self.norm_f = nn.RMSNorm(d_model, eps=1e-5)
        self.scan_options = ScanOptions()
        # the unbound function, so that a deepcopy of the stack steps with its own weights
        self.compiled_step = CompiledOrEager(LonghornStack._step_layers, "the Longhorn step", dynamic=False,
                                             fullgraph=True)

    def initial_state(self, batch: int = 1) -> LonghornState:
        conv, ssm = zip(*(m.initial_state(batch) for m in self.mixers))
        return LonghornState(list(conv), list(ssm), 0)

    def set_runtime(self, **options) -> None:
        """Change :class:`ScanOptions` fields (scan, block, compile, compile_step); they do not change the
        result."""
        self.scan_options = ScanOptions(**{**self.scan_options.__dict__, **options})

    def forward(self, h: torch.Tensor, state: LonghornState | None = None, gamma: float = 1.0,
                return_state: bool = True) -> tuple[torch.Tensor, LonghornState | None]:
        """Args: h (B, T, d_model); state to continue from (None: the start of a sequence); gamma the
        beta-scaling; return_state False skips nothing here (the state is tiny) but returns None.
        Returns: (features (B, T, d_model), the state after the T steps); ``state`` is not modified."""
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma (beta-scaling) must be in (0, 1], got {gamma}")
        state = state or self.initial_state(h.shape[0])
        if h.shape[1] == 1 and self._can_step(state, h):
            return self._step(h, state, gamma, return_state)
        if h.shape[1] > INFERENCE_CHUNK and not torch.is_grad_enabled():
            # a long prompt in pieces, the state carried: each piece's activations stay in the cache (the
            # same result: tests/models/test_longhorn.py)
            outs = []
            for i in range(0, h.shape[1], INFERENCE_CHUNK):
                out, state = self.forward(h[:, i:i + INFERENCE_CHUNK], state, gamma)
                outs.append(out)
            return torch.cat(outs, 1), (state if return_state else None)
        h = h.to(self.norm_f.weight.dtype)  # the residual stream stays in the weights' precision under autocast
        new = LonghornState(steps=state.steps + h.shape[1])
        for norm, mixer, cs, ss in zip(self.norms, self.mixers, state.conv, state.ssm):
            out, cs, ss = mixer(norm(h), cs, ss, gamma, self.scan_options)
            h = h + out
            new.conv.append(cs)
            new.ssm.append(ss)
        return self.norm_f(h), (new if return_state else None)

    def _can_step(self, state: LonghornState, h: torch.Tensor) -> bool:
        """Whether a one-step call can take :meth:`LonghornMixer.step`: inference (no autograd, no autocast)
        with the weights, states and input in one float32/float64 dtype (what the control loop runs)."""
        dt = self.norm_f.weight.dtype
        return (not torch.is_grad_enabled() and (dt is torch.float32 or dt is torch.float64)
                and h.dtype is dt and state.ssm[0].dtype is dt and state.conv[0].dtype is dt
                and not torch.is_autocast_enabled(h.device.type))

    def _step_layers(self, h: torch.Tensor, conv: list[torch.Tensor], ssm: list[torch.Tensor],
                     gamma: float) -> tuple[torch.Tensor, list[torch.Tensor], list[torch.Tensor]]:
        """The stack for one step, tensors in and out (what ``compile_step`` compiles). h: (B, d_model)."""
        new_conv, new_ssm = [], []
        for norm, mixer, cs, ss in zip(self.norms, self.mixers, conv, ssm):
            out, cs, ss = mixer.step(F.rms_norm(h, norm.normalized_shape, norm.weight, norm.eps), cs, ss, gamma)
            h = h + out
            new_conv.append(cs)
            new_ssm.append(ss)
        return F.rms_norm(h, self.norm_f.normalized_shape, self.norm_f.weight, self.norm_f.eps), new_conv, new_ssm

    def _step(self, h: torch.Tensor, state: LonghornState, gamma: float,
              return_state: bool) -> tuple[torch.Tensor, LonghornState | None]:
        """:meth:`forward` for T == 1 at inference: eager, or torch.compile'd with ``compile_step``."""
        run = LonghornStack._step_layers
        conv, ssm = state.conv, state.ssm
        if self.scan_options.compile_step and not self.compiled_step.failed:
            run = self.compiled_step
            # The compiled graph is specialised to standard strides (a prefill state can be a slice of a
            # longer tensor): copy any state laid out otherwise, so it never recompiles (seconds).
            conv, ssm = [_standard_strides(t) for t in conv], [_standard_strides(t) for t in ssm]
        out, conv, ssm = run(self, h[:, 0], conv, ssm, gamma)
        return out[:, None], (LonghornState(conv, ssm, state.steps + 1) if return_state else None)
