"""The fused Longhorn scan leaves torch's thread count as the caller set it.

numba's OpenMP threading layer shares the OpenMP runtime with torch: its first kernel launch set the
runtime's thread count to NUMBA_NUM_THREADS, so a policy_node that asked torch for 1 thread ran every
control step (and its state check) on 2 after its first prefill. Each case runs in a fresh process:
only the first launch of a process did it.
"""
import os
import subprocess
import sys

import pytest

from robossm_ros.models import longhorn_fused as lf

pytestmark = pytest.mark.skipif(not lf.fused_available(), reason=f"numba missing: {lf.unavailable_reason()}")

_SCRIPT = """
import sys
import torch
from robossm_ros.models import longhorn_fused as lf

torch.set_num_threads(int(sys.argv[1]))
B, T, d, m = 1, int(sys.argv[2]), 64, 16
g = torch.Generator().manual_seed(0)
x, k, q = (torch.randn(B, T, n, generator=g) for n in (d, m, m))
beta, s0 = torch.rand(B, T, d, generator=g), torch.zeros(B, d, m)
with torch.no_grad():
    lf.fused_scan(x, k, q, beta, s0)
print(torch.get_num_threads())
"""


@pytest.mark.parametrize("threads, steps", [(1, 8), (1, 512), (2, 8)])
def test_fused_scan_keeps_torchs_thread_count(threads, steps):
    """1 thread stays 1 (a short and a long scan); 2 stay 2 although a short scan runs on one numba thread."""
    env = dict(os.environ, NUMBA_NUM_THREADS="2", OMP_NUM_THREADS="2")
    r = subprocess.run([sys.executable, "-c", _SCRIPT, str(threads), str(steps)], env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert int(r.stdout.split()[-1]) == threads
