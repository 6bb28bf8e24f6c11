from torchrl_defog.data.minari import load_dataset
from torchrl_defog.datasets import generate_dataset


def test_relative_output_root(tmp_path, monkeypatch):
    # regression: a relative --out used to be joined twice by Minari
    monkeypatch.chdir(tmp_path)
    path = generate_dataset("hopper", "random", steps=40, out="rel/data")
    assert path.is_absolute() and path.exists()
    assert load_dataset("defog/hopper/random-v0", root="rel/data")["action"].shape == (40, 3)
