import pytest


@pytest.fixture
def minari_root(tmp_path, monkeypatch):
    """An empty Minari root, also exported as MINARI_DATASETS_PATH."""
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root
