"""ICRT baseline: a LLaMA-style causal Transformer (RMSNorm, RoPE, SwiGLU) on the same observation
embeddings as RoboSSM, with a KV cache (prompt prefill, then one token per control step).

Heads: the paper gives 6 heads at width 512, which does not divide; we use 8 heads of 64.
Positions: RoPE angles are computed from the absolute position on the fly, so positions past the training
length work exactly as in ICRT (no table to run out of); whether the model generalises there is what the
experiments measure. With ``use_prompts=False, use_language=True`` this is the MTL-TF baseline.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from robossm_ros.models.encoders import TINY_ENCODER
from robossm_ros.models.linear import Linear
from robossm_ros.models.longhorn import LonghornMixer
from robossm_ros.models.policy import SequencePolicy
from robossm_ros.models.policy_config import PolicyConfig

_TINY_ENCODER = TINY_ENCODER  # the name the nodes' tests import it by
CACHE_RESERVE = 1024
"""Extra KV slots allocated beyond the prompt, so an episode of up to this many control steps never
reallocates (growth doubles the capacity: amortised O(1) per step after that)."""


def matched_ffn_hidden(d_model: int) -> int:
    """SwiGLU width that gives a Transformer block (attention 4 d^2 + SwiGLU 3 d h) the parameter count of a
    Longhorn block of the same width (416 at d_model 512), so RoboSSM vs ICRT compares backbones, not sizes."""
    with torch.device("meta"):
        longhorn = sum(p.numel() for p in LonghornMixer(d_model).parameters())
    h = (longhorn - 4 * d_model * d_model) / (3 * d_model)
    return max(32, int(round(h / 32)) * 32)


@dataclass
class ICRTConfig(PolicyConfig):
    """ICRT hyperparameters (policy fields in PolicyConfig, Transformer fields here)."""

    n_head: int = 4
    """Attention heads; d_model / n_head must be even (RoPE rotates pairs). Paper preset: 8 heads of 64."""
    ffn_hidden: int = 0
    """SwiGLU hidden width; 0 = parameter-matched to a Longhorn block (see matched_ffn_hidden)."""
    rope_base: float = 10000.0
    """RoPE base (LLaMA's)."""

    PRESETS = {
        "paper": dict(d_model=512, n_layer=4, n_head=8),
        "cpu": dict(d_model=256, n_layer=4, n_head=4),
        "tiny": dict(d_model=32, n_layer=2, n_head=2, ffn_hidden=64, encoder=TINY_ENCODER),
    }

    def __post_init__(self):
        super().__post_init__()
        if self.n_head < 1 or self.d_model % self.n_head or (self.d_model // self.n_head) % 2:
            raise ValueError(f"ICRTConfig: d_model ({self.d_model}) must split into n_head ({self.n_head}) "
                             "heads of even size")
        if self.ffn_hidden < 0 or self.rope_base <= 1:
            raise ValueError(f"ICRTConfig: need ffn_hidden >= 0 and rope_base > 1, got {self.ffn_hidden}, "
                             f"{self.rope_base}")

    @property
    def ffn_width(self) -> int:
        return self.ffn_hidden or matched_ffn_hidden(self.d_model)


class KVCache:
    """The ICRT recurrent state: keys/values of every past token, (n_layer, B, n_head, capacity, head_dim).

    States are immutable to their users: a step writes the new token's K/V at slot ``length``, in place only
    if no other state has written there yet (``_tail`` is shared by every state on the same buffers);
    otherwise it copies first. So a linear rollout is O(1) per step, and a kept prompt state (or a clone)
    stays valid however other states continue from it.
    """

    def __init__(self, k: torch.Tensor, v: torch.Tensor, length: int, tail: list[int]):
        self.k, self.v, self.length, self._tail = k, v, length, tail

    @classmethod
    def empty(cls, n_layer: int, batch: int, n_head: int, head_dim: int, device, dtype) -> "KVCache":
        z = torch.zeros(n_layer, batch, n_head, 0, head_dim, device=device, dtype=dtype)
        return cls(z, z.clone(), 0, [0])

    @property
    def steps(self) -> int:
        return self.length

    @property
    def capacity(self) -> int:
        return self.k.shape[3]

    def clone(self) -> "KVCache":
        """Cheap: shares the buffers copy-on-write (see the class docstring)."""
        return KVCache(self.k, self.v, self.length, self._tail)

    def writable(self, n: int) -> "KVCache":
        """A cache with this one's contents whose slots [length, length + n) may be written."""
        if self._tail[0] == self.length and self.length + n <= self.capacity:
            return KVCache(self.k, self.v, self.length, self._tail)
        cap = max(self.length + n + CACHE_RESERVE, 2 * self.capacity if self.length + n > self.capacity
                  else self.capacity)
        shape = (*self.k.shape[:3], cap, self.k.shape[4])
        k = self.k.new_empty(shape)
        v = self.v.new_empty(shape)
        k[:, :, :, :self.length] = self.k[:, :, :, :self.length]
        v[:, :, :, :self.length] = self.v[:, :, :, :self.length]
        return KVCache(k, v, self.length, [self.length])

    def advance(self, n: int) -> None:
        self.length += n
        self._tail[0] = self.length


def rope_tables(pos0: int, T: int, head_dim: int, base: float, like: torch.Tensor):
    """cos/sin (T, head_dim) for absolute positions pos0 .. pos0 + T - 1 (angles in float64: exact far out)."""
    inv = base ** (-torch.arange(0, head_dim, 2, dtype=torch.float64, device=like.device) / head_dim)
    ang = torch.arange(pos0, pos0 + T, dtype=torch.float64, device=like.device)[:, None] * inv[None, :]
    ang = torch.cat([ang, ang], dim=-1)
    return ang.cos().to(like.dtype), ang.sin().to(like.dtype)


def apply_rope(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Rotate-half RoPE. x (B, H, T, hd); cos, sin (T, hd)."""
    x1, x2 = x.chunk(2, dim=-1)
    return x * cos + torch.cat([-x2, x1], dim=-1) * sin


class Attention(nn.Module):
    def __init__(self, d_model: int, n_head: int):
        super().__init__()
        self.n_head, self.head_dim = n_head, d_model // n_head
        self.qkv = Linear(d_model, 3 * d_model, bias=False)
        self.out = Linear(d_model, d_model, bias=False)

    def forward(self, x, cos, sin, pos0: int, cache: KVCache | None, layer: int) -> torch.Tensor:
        """x (B, T, d); with a cache, writes this chunk's K/V at [pos0, pos0 + T) and attends to [0, pos0 + T)."""
        B, T, d = x.shape
        q, k, v = self.qkv(x).view(B, T, 3, self.n_head, self.head_dim).permute(2, 0, 3, 1, 4)  # (B, H, T, hd)
        q, k = apply_rope(q, cos, sin), apply_rope(k, cos, sin)
        if cache is not None:
            cache.k[layer, :, :, pos0:pos0 + T] = k
            cache.v[layer, :, :, pos0:pos0 + T] = v
            k, v = cache.k[layer, :, :, :pos0 + T], cache.v[layer, :, :, :pos0 + T]
        if T == 1:  # one new token attends to everything before it: no mask
            y = F.scaled_dot_product_attention(q, k, v)
        elif pos0 == 0:
            y = F.scaled_dot_product_attention(q, k, v, is_causal=True)
        else:  # a chunk continuing a cache: query i (position pos0 + i) sees keys 0 .. pos0 + i
            mask = torch.ones(T, pos0 + T, dtype=torch.bool, device=x.device).tril(pos0)
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        return self.out(y.transpose(1, 2).reshape(B, T, d))


class SwiGLU(nn.Module):
    def __init__(self, d_model: int, hidden: int):
        super().__init__()
        self.w_gate = Linear(d_model, hidden, bias=False)
        self.w_up = Linear(d_model, hidden, bias=False)
        self.w_down = Linear(hidden, d_model, bias=False)

    def forward(self, x):
        return self.w_down(F.silu(self.w_gate(x)) * self.w_up(x))


class TransformerBlock(nn.Module):
    def __init__(self, d_model: int, n_head: int, ffn_hidden: int):
        super().__init__()
        self.attn_norm = nn.RMSNorm(d_model, eps=1e-5)
        self.attn = Attention(d_model, n_head)
        self.ffn_norm = nn.RMSNorm(d_model, eps=1e-5)
        self.ffn = SwiGLU(d_model, ffn_hidden)

    def forward(self, h, cos, sin, pos0, cache, layer):
        h = h + self.attn(self.attn_norm(h), cos, sin, pos0, cache, layer)
        return h + self.ffn(self.ffn_norm(h))


class TransformerStack(nn.Module):
    """n_layer pre-norm LLaMA blocks and a final RMSNorm; the same call signature as LonghornStack."""

    def __init__(self, config: ICRTConfig):
        super().__init__()
        self.config = config
        self.layers = nn.ModuleList(TransformerBlock(config.d_model, config.n_head, config.ffn_width)
                                    for _ in range(config.n_layer))
        self.norm_f = nn.RMSNorm(config.d_model, eps=1e-5)

    def initial_state(self, batch: int = 1) -> KVCache:
        p = self.norm_f.weight
        c = self.config
        return KVCache.empty(c.n_layer, batch, c.n_head, c.d_model // c.n_head, p.device, p.dtype)

    def forward(self, h: torch.Tensor, state: KVCache | None = None, gamma: float = 1.0,
                return_state: bool = True) -> tuple[torch.Tensor, KVCache | None]:
        """Args: h (B, T, d_model); state: cache to continue from (None: start of a sequence; it is not
        modified); return_state False runs without a cache (training). Returns (features, new cache)."""
        if gamma != 1.0:
            raise ValueError(f"gamma (beta-scaling) is a Longhorn setting; ICRT accepts only gamma=1, got {gamma}")
        B, T, _ = h.shape
        cache = None
        if return_state:
            cache = (state if state is not None else self.initial_state(B)).writable(T)
        elif state is not None:
            raise ValueError("TransformerStack: continuing from a state needs return_state=True")
        pos0 = cache.length if cache is not None else 0
        h = h.to(self.norm_f.weight.dtype)  # the residual stream stays in the weights' precision under autocast
        cos, sin = rope_tables(pos0, T, self.config.d_model // self.config.n_head, self.config.rope_base, h)
        for i, layer in enumerate(self.layers):
            h = layer(h, cos, sin, pos0, cache, i)
        if cache is not None:
            cache.advance(T)
        return self.norm_f(h), cache


class ICRTPolicy(SequencePolicy):
    """The ICRT baseline (or MTL-TF); see :class:`~robossm_ros.models.policy.SequencePolicy` for the API."""

    model_type = "icrt"
    mtl_name = "mtl-tf"
    config_class = ICRTConfig

    def build_backbone(self, config: ICRTConfig) -> TransformerStack:
        return TransformerStack(config)
