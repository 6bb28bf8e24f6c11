import os

import gymnasium as gym
import h5py
import minari
import numpy as np
import pytest

from torchrl_defog.data.minari import dataset_info, load_dataset
from torchrl_defog.datasets import collect_dataset, generate_dataset, write_minari_dataset
from torchrl_defog.datasets.policies import POLICY_DIR
from torchrl_defog.datasets.rollout import Episode

HOPPER_POLICY = (POLICY_DIR / "hopper.npz").is_file()


def _raw(path):
    with h5py.File(path / "data" / "main_data.hdf5", "r") as f:
        keys = sorted(f.keys(), key=lambda k: int(k.split("_")[1]))
        return [{k: f[g][k][()] for k in f[g] if k != "infos"} | dict(f[g].attrs) for g in keys]


def test_random_roundtrip_against_raw_hdf5_and_minari(minari_root):
    path = generate_dataset("hopper", "random", steps=120, seed=3)
    assert path == minari_root / "defog" / "hopper" / "random-v0"
    raw = _raw(path)
    td = load_dataset("defog/hopper/random-v0")  # by id, via MINARI_DATASETS_PATH
    assert td.batch_size == (120,) and sum(len(e["rewards"]) for e in raw) == 120
    start = 0
    for e, ep in enumerate(raw):
        n = len(ep["rewards"])
        sl = slice(start, start + n)
        np.testing.assert_array_equal(td["observation"][sl].numpy(),
                                      ep["observations"][:-1].astype(np.float32))
        np.testing.assert_array_equal(td["next", "observation"][sl].numpy(),
                                      ep["observations"][1:].astype(np.float32))
        np.testing.assert_array_equal(td["action"][sl].numpy(), ep["actions"])
        np.testing.assert_array_equal(td["next", "reward"][sl, 0].numpy(),
                                      ep["rewards"].astype(np.float32))
        np.testing.assert_array_equal(td["next", "terminated"][sl, 0].numpy(), ep["terminations"])
        assert (td["episode"][sl] == e).all()
        np.testing.assert_array_equal(td["timestep"][sl, 0].numpy(), np.arange(n))
        start += n
    # the last episode is cut at exactly 120 steps and marked truncated
    assert raw[-1]["truncations"][-1] and not raw[-1]["terminations"][-1]
    # Minari itself reads the same thing
    ds = minari.load_dataset("defog/hopper/random-v0")
    assert ds.total_steps == 120 and ds.total_episodes == len(raw)
    np.testing.assert_array_equal(next(ds.iterate_episodes()).observations, raw[0]["observations"])


def test_metadata(minari_root):
    generate_dataset("hopper", "random", steps=30, seed=5)
    info = dataset_info("defog/hopper/random-v0")
    assert info.env_id == "Hopper-v5" and info.level == "random" and info.seed == 5
    assert (info.ref_min_score, info.ref_max_score) == (-20.272305, 3234.3)
    assert info.observation_shape == (11,) and info.action_shape == (3,)
    np.testing.assert_array_equal(info.action_low, -np.ones(3))
    assert info.total_steps == 30
    assert info.normalized_score(3234.3) == pytest.approx(100.0)
    assert info.metadata["defog"]["generator"] == "torchrl_defog.datasets.generate"


def test_values_equal_the_rollout(minari_root):
    """Replaying the stored actions from the stored reset seed reproduces the stored data."""
    path = generate_dataset("hopper", "random", episodes=3, seed=1)
    env = gym.make("Hopper-v5")
    for ep in _raw(path):
        obs, _ = env.reset(seed=int(ep["seed"]))
        np.testing.assert_array_equal(obs, ep["observations"][0])
        for t, a in enumerate(ep["actions"]):
            obs, r, term, _, _ = env.step(a)
            np.testing.assert_array_equal(obs, ep["observations"][t + 1])
            assert r == ep["rewards"][t]
        assert term == ep["terminations"][-1]


def test_deterministic_and_independent_of_batching(tmp_path):
    a = load_dataset(generate_dataset("hopper", "random", steps=200, seed=7, out=tmp_path / "a"))
    b = load_dataset(
        generate_dataset("hopper", "random", steps=200, seed=7, out=tmp_path / "b", n_envs=1)
    )
    c = load_dataset(generate_dataset("hopper", "random", steps=200, seed=8, out=tmp_path / "c"))
    assert (a == b).all()
    assert not (a["action"] == c["action"]).all()


@pytest.mark.skipif(not HOPPER_POLICY, reason="hopper policy not shipped")
@pytest.mark.parametrize("level", ["expert", "medium", "medium-replay"])
def test_policy_levels_tiny(tmp_path, level):
    r = collect_dataset("hopper", level, size="tiny", out=tmp_path, seed=0)
    td = load_dataset(r.path, env="hopper")
    assert r.transitions == td.numel() == 300
    assert (td["action"].abs() <= 1).all()
    r2 = collect_dataset("hopper", level, size="tiny", out=tmp_path / "again", seed=0)
    assert (load_dataset(r2.path) == td).all()


def test_interrupted_collection_leaves_no_dataset(minari_root, monkeypatch):
    from minari.dataset._storages import hdf5_storage

    def boom(self, episodes):
        raise KeyboardInterrupt("simulated interruption while writing")

    monkeypatch.setattr(hdf5_storage.HDF5Storage, "update_episodes", boom)
    with pytest.raises(KeyboardInterrupt):
        generate_dataset("hopper", "random", steps=50)
    assert not (minari_root / "defog" / "hopper" / "random-v0").exists()
    assert not [p for p in minari_root.iterdir() if p.name.startswith(".defog")]
    assert minari.list_local_datasets() == {}
    with pytest.raises(FileNotFoundError, match="defog collect --env hopper --level random"):
        load_dataset("defog/hopper/random-v0")


def test_overwrite(tmp_path):
    generate_dataset("hopper", "random", steps=20, out=tmp_path)
    with pytest.raises(FileExistsError, match="overwrite"):
        generate_dataset("hopper", "random", steps=20, out=tmp_path)
    generate_dataset("hopper", "random", steps=25, out=tmp_path, overwrite=True)
    assert load_dataset(tmp_path / "defog/hopper/random-v0").numel() == 25


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(env="ant"), "unknown env 'ant'"),
        (dict(level="medium-expert"), "unknown level"),
        (dict(steps=0), "`steps` must be a positive integer"),
        (dict(episodes=2.5), "`episodes` must be a positive integer"),
        (dict(episodes=2, steps=10), "either `episodes` or `steps`"),
        (dict(seed=-1), "`seed`"),
    ],
)
def test_bad_arguments(tmp_path, kwargs, match):
    kw = dict(env="hopper", level="random", out=tmp_path) | kwargs
    with pytest.raises(ValueError, match=match):
        collect_dataset(**kw)


def test_writer_rejects_nan_and_empty(tmp_path):
    obs = np.zeros((3, 11))
    ok = Episode(0, 0, obs, np.zeros((2, 3)), np.ones(2), True, False)
    bad = Episode(1, 0, obs, np.zeros((2, 3)), np.array([1.0, np.nan]), True, False)
    empty = Episode(1, 0, obs[:1], np.zeros((0, 3)), np.zeros(0), False, True)
    with pytest.raises(ValueError, match="episode 1: non-finite values in rewards"):
        write_minari_dataset("defog/hopper/x-v0", [ok, bad], "Hopper-v5", root=tmp_path)
    with pytest.raises(ValueError, match="episode 1 is empty"):
        write_minari_dataset("defog/hopper/x-v0", [ok, empty], "Hopper-v5", root=tmp_path)
    with pytest.raises(ValueError, match="no episodes"):
        write_minari_dataset("defog/hopper/x-v0", [], "Hopper-v5", root=tmp_path)
    assert not os.path.exists(tmp_path / "defog/hopper/x-v0")
