"""One comparison for the resume tests: two checkpoint states equal entry for entry, bit for bit."""
import torch


def assert_same_state(a, b, where="") -> None:
    """``a`` and ``b`` (tensors, dicts, lists, tuples, plain values) equal all the way down;
    ``where`` names the first entry that differs."""
    assert type(a) is type(b), where
    if isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            assert_same_state(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same_state(x, y, f"{where}[{i}]")
    else:
        assert a == b, where
