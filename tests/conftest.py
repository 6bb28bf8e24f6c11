"""Suite-wide settings: one torch thread per test process.

The suite runs with ``pytest -n 2`` on 2 cores; tiny models gain nothing from intra-op threads
and two workers with two threads each oversubscribe the machine (10-30x slower matmuls).
"""
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import torch

torch.set_num_threads(1)


import pytest

#: The device the device-agnostic tests run on: ``DEFOG_TEST_DEVICE=cuda pytest ...`` runs the
#: same suite on a GPU (benchmarks/gpu_check.sh); the default is the CPU.
TEST_DEVICE = os.environ.get("DEFOG_TEST_DEVICE", "cpu")


@pytest.fixture
def device():
    """``torch.device(DEFOG_TEST_DEVICE)``; skips cleanly when that device is missing."""
    dev = torch.device(TEST_DEVICE)
    if dev.type == "cuda" and not torch.cuda.is_available():
        pytest.skip(f"DEFOG_TEST_DEVICE={TEST_DEVICE} but CUDA is not available")
    if dev.type == "mps" and not torch.backends.mps.is_available():
        pytest.skip(f"DEFOG_TEST_DEVICE={TEST_DEVICE} but MPS is not available")
    return dev


@pytest.fixture(scope="session")
def tiny_dataset_root(tmp_path_factory):
    """A small Hopper medium dataset generated from the bundled policy (a few seconds)."""
    from torchrl_defog.datasets import generate_dataset

    root = tmp_path_factory.mktemp("minari")
    generate_dataset("hopper", "medium", steps=1500, out=root)
    return root
