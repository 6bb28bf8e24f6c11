import pytest


@pytest.fixture(scope="session")
def tiny_checkpoint(tiny_dataset_root, tmp_path_factory):
    """``final.pt`` of a tiny DeFog run (Hopper, hidden 16, K 5)."""
    from torchrl_defog.configs import get_preset
    from torchrl_defog.trainers.recipe import train_run

    out = tmp_path_factory.mktemp("run")
    train_run(get_preset("tiny", dataset_root=str(tiny_dataset_root)), out)
    return out / "final.pt"
