"""The Minari -> TED loader on hand-made datasets, checked value by value."""
import h5py
import numpy as np
import pytest
import torch

from torchrl_defog.data.minari import (
    check_env_compatible,
    check_not_all_zero,
    dataset_info,
    episode_returns,
    load_dataset,
    resolve_dataset_path,
)
from torchrl_defog.datasets import write_minari_dataset
from torchrl_defog.datasets.rollout import Episode

OBS_DIM, ACT_DIM = 11, 3


def _episode(i, n, rewards, terminated, truncated):
    obs = np.arange((n + 1) * OBS_DIM, dtype=np.float64).reshape(n + 1, OBS_DIM) + 100 * i
    act = np.full((n, ACT_DIM), 0.1 * (i + 1), dtype=np.float32)
    return Episode(i, 10 + i, obs, act, np.asarray(rewards, np.float64), terminated, truncated)


@pytest.fixture
def hand_made(tmp_path):
    eps = [
        _episode(0, 3, [1.0, 2.0, 3.0], True, False),
        _episode(1, 1, [5.0], False, True),
        _episode(2, 2, [-1.0, 0.5], False, False),  # ends with neither flag set
    ]
    path = write_minari_dataset("test/hand-v0", eps, "Hopper-v5", root=tmp_path,
                                ref_min_score=0.0, ref_max_score=10.0)
    return path, eps


def test_exact_layout(hand_made):
    path, eps = hand_made
    td = load_dataset(path)
    assert td.batch_size == (6,)
    assert td["episode"].tolist() == [0, 0, 0, 1, 2, 2]
    assert td["timestep"].squeeze(-1).tolist() == [0, 1, 2, 0, 0, 1]
    assert td["is_init"].squeeze(-1).tolist() == [True, False, False, True, True, False]
    assert td["return_to_go"].squeeze(-1).tolist() == [6.0, 5.0, 3.0, 5.0, -0.5, 0.5]
    assert td["next", "reward"].squeeze(-1).tolist() == [1.0, 2.0, 3.0, 5.0, -1.0, 0.5]
    assert td["next", "terminated"].squeeze(-1).tolist() == [0, 0, 1, 0, 0, 0]
    # the last episode has no flag in the file: the loader marks it truncated
    assert td["next", "truncated"].squeeze(-1).tolist() == [0, 0, 0, 1, 0, 1]
    assert td["next", "done"].squeeze(-1).tolist() == [0, 0, 1, 1, 0, 1]
    torch.testing.assert_close(
        td["observation"], torch.cat([torch.from_numpy(e.observations[:-1]) for e in eps]).float()
    )
    torch.testing.assert_close(
        td["next", "observation"],
        torch.cat([torch.from_numpy(e.observations[1:]) for e in eps]).float(),
    )
    assert td["action"][3].tolist() == pytest.approx([0.2] * ACT_DIM)
    for key, dtype in [("observation", torch.float32), ("action", torch.float32),
                       ("episode", torch.int64), ("timestep", torch.int64),
                       ("return_to_go", torch.float32), (("next", "reward"), torch.float32),
                       (("next", "done"), torch.bool)]:
        assert td[key].dtype == dtype, key
    assert td["episode"].shape == (6,) and td["timestep"].shape == (6, 1)
    assert episode_returns(td).tolist() == [6.0, 5.0, -0.5]


def test_paths_and_ids(hand_made, tmp_path, monkeypatch):
    path, _ = hand_made
    ref = load_dataset(path)
    assert (load_dataset(path / "data") == ref).all()
    assert (load_dataset(path / "data" / "main_data.hdf5") == ref).all()
    assert (load_dataset("test/hand-v0", root=tmp_path) == ref).all()
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    assert (load_dataset("test/hand-v0") == ref).all()
    assert resolve_dataset_path("test/hand-v0") == path / "data"


def test_info(hand_made):
    info = dataset_info(hand_made[0])
    assert info.dataset_id == "test/hand-v0" and info.env_id == "Hopper-v5"
    assert info.total_episodes == 3 and info.total_steps == 6
    assert info.level is None and info.seed is None  # not a defog-generated dataset
    assert info.normalized_score(5.0) == pytest.approx(50.0)


def test_missing_dataset(tmp_path):
    with pytest.raises(FileNotFoundError, match="no Minari dataset 'nope/x-v0'.*download=True"):
        load_dataset("nope/x-v0", root=tmp_path)
    with pytest.raises(FileNotFoundError, match="defog collect --env walker2d --level expert"):
        load_dataset("defog/walker2d/expert-v0", root=tmp_path)
    with pytest.raises(FileNotFoundError):
        load_dataset(tmp_path / "not-there")


def test_env_mismatch(hand_made):
    path, _ = hand_made
    load_dataset(path, env="hopper")
    with pytest.raises(ValueError, match=r"observation shape \(11,\) in the dataset, \(17,\)"):
        load_dataset(path, env="Walker2d-v5")
    with pytest.raises(ValueError, match="does not match env 'HalfCheetah-v5'"):
        check_env_compatible(dataset_info(path), "halfcheetah")


def _edit(path, fn):
    with h5py.File(path / "data" / "main_data.hdf5", "r+") as f:
        fn(f)


def test_nan_is_reported(hand_made):
    path, _ = hand_made

    def poison(f):
        obs = f["episode_1"]["observations"][()]
        obs[1, 4] = np.nan
        f["episode_1"]["observations"][...] = obs

    _edit(path, poison)
    with pytest.raises(ValueError, match="episode 1 has a non-finite value in observations at step 1"):
        load_dataset(path)


def _replace(group, key, fn):
    data = group[key][()]
    del group[key]
    group[key] = fn(data)


def test_empty_episode_is_reported(hand_made):
    def empty(f):
        for k in ("actions", "rewards", "terminations", "truncations", "observations"):
            _replace(f["episode_1"], k, lambda d, k=k: d[:1] if k == "observations" else d[:0])

    _edit(hand_made[0], empty)
    with pytest.raises(ValueError, match="episode 1 is empty"):
        load_dataset(hand_made[0])


def test_inconsistent_lengths_are_reported(hand_made):
    _edit(hand_made[0], lambda f: _replace(f["episode_0"], "observations", lambda d: d[:-1]))
    with pytest.raises(ValueError, match="episode 0 has 3 observations and 3 actions for 3 rewards"):
        load_dataset(hand_made[0])


def test_all_zero_guard(hand_made):
    td = load_dataset(hand_made[0])
    assert check_not_all_zero(td) is td
    zero = td.clone()
    zero["observation"].zero_()
    with pytest.raises(RuntimeError, match="every value of 'observation' reads back as 0"):
        check_not_all_zero(zero, "MinariExperienceReplay")
