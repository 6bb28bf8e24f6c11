"""The fast CPU dropout: the same masks as the first releases' ``randint`` draw, the same values
as ``where(keep, x * scale, 0)``, and the gradient of a dropout."""
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrl_defog.modules._dropout import _keep_mask, fast_dropout


def _reference_keep(shape, p):
    """The mask as the first releases drew it: ``randint`` over the full int64 range."""
    n = math.prod(shape)
    bits = torch.randint(-(2**63), 2**63 - 1, ((n + 3) // 4,), dtype=torch.int64)
    return (bits.view(torch.int16)[:n] >= round(p * 65536) - 32768).view(shape)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 4099), p=st.sampled_from([0.05, 0.1, 0.5, 0.9]))
def test_keep_mask_bits_equal_the_randint_draw(seed, n, p):
    # sizes not divisible by 4 too: the last 64-bit draw is cut
    torch.manual_seed(seed)
    ref = _reference_keep((n,), p)
    after_ref = torch.rand(2)
    torch.manual_seed(seed)
    got = _keep_mask(torch.Size((n,)), p, "cpu")
    after_got = torch.rand(2)
    assert torch.equal(got, ref)
    assert torch.equal(after_got, after_ref)  # the generator moved on by as many draws


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.bfloat16])
@pytest.mark.parametrize("p", [0.1, 0.3])
def test_values_and_gradient_equal_the_where_formulation(dtype, p):
    x = torch.randn(6, 7, 5, dtype=dtype, requires_grad=True)
    g = torch.randn(6, 7, 5, dtype=dtype)
    torch.manual_seed(1)
    y = fast_dropout(x, p)
    y.backward(g)
    torch.manual_seed(1)
    keep = _reference_keep(x.shape, p)
    x2 = x.detach().clone().requires_grad_(True)
    y2 = torch.where(keep, x2 * (1.0 / (1.0 - p)), torch.zeros((), dtype=dtype))
    y2.backward(g)
    assert y.dtype == dtype and x.grad.dtype == dtype
    assert torch.equal(y, y2)  # equal as numbers (a dropped negative may be -0.0)
    assert torch.equal(x.grad, x2.grad)
    assert torch.equal(y == 0, ~keep | (x == 0))


def test_rate_and_expectation():
    torch.manual_seed(0)
    y = fast_dropout(torch.ones(200_000), 0.2)
    assert abs(float((y == 0).float().mean()) - 0.2) < 0.005
    assert abs(float(y.mean()) - 1.0) < 0.01


def test_edge_rates_and_eval():
    x = torch.randn(50)
    assert fast_dropout(x, 0.0) is x
    assert fast_dropout(x, 0.5, training=False) is x
    assert torch.equal(fast_dropout(x, 1.0), torch.zeros(50))
