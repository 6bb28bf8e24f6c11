"""Fixtures of the Hydra tests (each module skips itself without hydra-core)."""
import pytest


@pytest.fixture(scope="session")
def hopper_data(tmp_path_factory):
    """A Minari root with a small Hopper medium dataset (1500 steps, a few seconds)."""
    from torchrl_defog.datasets import generate_dataset

    root = tmp_path_factory.mktemp("hydra_minari")
    path = generate_dataset("hopper", "medium", steps=1500, out=root)
    return root, path
