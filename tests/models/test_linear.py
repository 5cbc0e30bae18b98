"""The models' linear layer: oneDNN for large float32 inference products, F.linear for everything else."""
import pytest
import torch
import torch.nn.functional as F

from robossm_ros.models import linear as L
from robossm_ros.models.icrt import ICRTPolicy
from robossm_ros.models.robossm import RoboSSMPolicy

needs_onednn = pytest.mark.skipif(not torch.backends.mkldnn.is_available(), reason="PyTorch built without oneDNN")


def _product(rows, k=512, n=2048, bias=True, dtype=torch.float32):
    g = torch.Generator().manual_seed(rows)
    x = torch.randn(rows, k, generator=g, dtype=dtype)
    w = torch.randn(n, k, generator=g, dtype=dtype) / k ** 0.5
    b = torch.randn(n, generator=g, dtype=dtype) if bias else None
    return x, w, b


@needs_onednn
@pytest.mark.parametrize("bias", [True, False])
def test_large_inference_product_goes_to_onednn_and_equals_f_linear(bias):
    x, w, b = _product(300, bias=bias)
    with torch.no_grad():
        assert L.uses_onednn(x, w)
        got = L.linear(x, w, b)
        ref = F.linear(x.double(), w.double(), None if b is None else b.double())
    assert got.dtype == torch.float32 and got.shape == (300, 2048)
    torch.testing.assert_close(got.double(), ref, rtol=1e-5, atol=1e-5)


@needs_onednn
def test_leading_dims_and_non_contiguous_input():
    x, w, b = _product(2 * 150)
    x3 = x.view(2, 150, 512).transpose(0, 1)  # (150, 2, 512), not contiguous
    with torch.no_grad():
        assert L.uses_onednn(x3, w)
        got = L.linear(x3, w, b)
    assert got.shape == (150, 2, 2048)
    torch.testing.assert_close(got, F.linear(x3, w, b), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("case", ["grad", "float64", "small", "narrow", "autocast"])
def test_everything_else_stays_on_f_linear(case):
    x, w, b = _product(300, dtype=torch.float64 if case == "float64" else torch.float32)
    if case == "small":
        x = x[:4]
    if case == "narrow":
        x, w = x[:, :9].contiguous(), w[:, :9].contiguous()
    if case == "grad":
        w.requires_grad_(True)
        assert not L.uses_onednn(x, w)
        y = L.linear(x, w, b)
        y.sum().backward()  # autograd through F.linear
        assert w.grad is not None
        return
    with torch.no_grad():
        if case == "autocast":
            with torch.autocast("cpu", dtype=torch.bfloat16):
                assert not L.uses_onednn(x, w)
            return
        assert not L.uses_onednn(x, w)
        assert torch.equal(L.linear(x, w, b), F.linear(x, w, b))


@needs_onednn
@pytest.mark.parametrize("cls", [RoboSSMPolicy, ICRTPolicy])
def test_prefill_with_onednn_equals_prefill_without(cls, monkeypatch):
    """A whole prefill (the encoder, the backbone) gives the same state with and without the oneDNN path."""
    from robossm_ros.bench.runtime import random_episodes
    torch.manual_seed(0)
    policy = cls(cls.config_class.from_name("tiny", d_model=64)).eval()
    prompt = random_episodes(2, 40, policy.config.encoder.image_size, seed=3)
    calls = []
    real = torch._C._nn.mkldnn_linear

    def counting(*a):
        calls.append(1)
        return real(*a)
    monkeypatch.setattr(torch._C._nn, "mkldnn_linear", counting)
    monkeypatch.setattr(L, "ONEDNN_MIN_MACS", 1)
    fast = policy.prefill(prompt)
    assert calls, "the prefill made no oneDNN product"
    monkeypatch.setattr(L, "_ONEDNN", False)
    n = len(calls)
    slow = policy.prefill(prompt)
    assert len(calls) == n
    obs = {"agentview": prompt[0].agentview[0], "wrist": prompt[0].wrist[0], "proprio": prompt[0].proprio[0]}
    a_fast, _ = policy.step(obs, fast)
    a_slow, _ = policy.step(obs, slow)
    assert abs(a_fast - a_slow).max() < 1e-4
