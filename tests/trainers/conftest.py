import pytest


@pytest.fixture(scope="session")
def tiny_dataset_root(tmp_path_factory):
    """A small Hopper medium dataset generated from the bundled policy (a few seconds)."""
    from torchrl_defog.datasets import generate_dataset

    root = tmp_path_factory.mktemp("minari")
    generate_dataset("hopper", "medium", steps=1500, out=root)
    return root
