"""The models' linear layer: ``nn.Linear``, with large inference batches on the CPU computed by oneDNN.

PyTorch's CPU ``F.linear`` calls MKL's sgemm, which reached only AVX2 speed (~120 GFLOP/s on one core) on
this project's AVX-512 AMD machine, where oneDNN's matmul (bundled with PyTorch, already the engine of its
CPU convolutions) reaches ~260 (``robossm bench runtime`` prints both). A prompt prefill or a feature-cache pass is almost all such products (thousands of rows), so
those calls go to oneDNN; everything else stays on ``F.linear``: training (autograd), float64 (the
reference of the float64 tests), autocast, other devices, code being compiled, and small products
(a control step's one row), where oneDNN's fixed cost per call is larger than its gain.

Both compute the same float32 product, to rounding (their summation orders differ):
``tests/models/test_linear.py``. The weights are converted for oneDNN on every call (~2 % of a prefill
product's time), so nothing is cached and a changed weight is always seen.
"""
from __future__ import annotations

from contextlib import contextmanager

import torch
import torch.nn.functional as F
from torch import nn

ONEDNN_MIN_MACS = 1 << 23
"""Multiply-adds from which a product goes to oneDNN (below it, its per-call cost eats the gain)."""
ONEDNN_MIN_ROWS = 16
"""Rows (batch x time) from which a product goes to oneDNN."""
ONEDNN_MIN_DIM = 16
"""Smallest input and output width oneDNN is used for (a 9-wide proprio input is 10x slower there)."""
_ONEDNN = torch.backends.mkldnn.is_available()


@contextmanager
def plain_products():
    """Within it, every product is ``F.linear`` (for code that must see them as ATen ops, e.g. a FLOP
    counter: ``torch.utils.flop_counter`` does not count oneDNN's)."""
    global _ONEDNN
    saved, _ONEDNN = _ONEDNN, False
    try:
        yield
    finally:
        _ONEDNN = saved


def uses_onednn(x: torch.Tensor, weight: torch.Tensor) -> bool:
    """Whether :func:`linear` computes ``x @ weight.T`` with oneDNN (see the module docstring)."""
    out_f, in_f = weight.shape
    rows = x.numel() // max(in_f, 1)
    # the size test first: it alone turns away a control step's products, at the cost of a few integer ops
    if rows < ONEDNN_MIN_ROWS or min(in_f, out_f) < ONEDNN_MIN_DIM or rows * in_f * out_f < ONEDNN_MIN_MACS:
        return False
    if not _ONEDNN or torch.compiler.is_compiling():
        return False
    if x.device.type != "cpu" or x.dtype != torch.float32 or weight.dtype != torch.float32 or x.dim() < 2:
        return False
    if torch.is_grad_enabled() and (x.requires_grad or weight.requires_grad):
        return False
    return not torch.is_autocast_enabled("cpu")


def linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """``F.linear(x, weight, bias)``; large float32 inference products on the CPU through oneDNN."""
    if not uses_onednn(x, weight):
        return F.linear(x, weight, bias)
    rows = x.reshape(-1, x.shape[-1]).contiguous()
    y = torch._C._nn.mkldnn_linear(rows.to_mkldnn(), weight.contiguous().to_mkldnn(),
                                   None if bias is None else bias.contiguous().to_mkldnn())
    return y.to_dense().view(*x.shape[:-1], weight.shape[0])


class Linear(nn.Linear):
    """``nn.Linear`` (same parameters, same state-dict keys) whose forward is :func:`linear`."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return linear(x, self.weight, self.bias)
