import json

import pytest
import torch
from tensordict import TensorDict

from torchrl_defog.data.stats import DatasetStats


def _td():
    return TensorDict(
        {
            "observation": torch.tensor([[0.0, 1.0], [2.0, 1.0], [4.0, 1.0], [6.0, 1.0]]),
            "action": torch.tensor([[-0.5], [0.25], [1.0], [0.0]]),
            "episode": torch.tensor([0, 0, 0, 1]),
            ("next", "reward"): torch.tensor([[1.0], [2.0], [3.0], [10.0]]),
        },
        batch_size=[4],
    )


def test_exact_values():
    s = DatasetStats.from_dataset(_td())
    assert s.obs_mean.tolist() == [3.0, 1.0]
    assert s.obs_std[0].item() == pytest.approx(5.0**0.5)
    assert s.obs_std[1].item() == pytest.approx(1e-6)  # constant feature floored at eps
    assert (s.obs_dim, s.act_dim, s.num_transitions, s.num_episodes) == (2, 1, 4, 2)
    assert s.max_episode_length == 3
    assert (s.return_mean, s.return_min, s.return_max, s.return_std) == (8.0, 6.0, 10.0, 2.0)
    assert s.action_low.tolist() == [-0.5] and s.action_high.tolist() == [1.0]


def test_bounds_from_arguments_and_info():
    s = DatasetStats.from_dataset(_td(), action_low=[-1.0], action_high=[1.0])
    assert s.action_low.tolist() == [-1.0] and s.action_high.tolist() == [1.0]

    class Info:
        action_low, action_high = [-2.0], [2.0]

    s = DatasetStats.from_dataset(_td(), info=Info())
    assert s.action_high.tolist() == [2.0]


def test_serialisation_roundtrip(tmp_path):
    s = DatasetStats.from_dataset(_td())
    d = s.to_dict()
    assert DatasetStats.from_dict(json.loads(json.dumps(d))) == s
    torch.save({"stats": s.state_dict()}, tmp_path / "ckpt.pt")
    back = DatasetStats.load_state_dict(torch.load(tmp_path / "ckpt.pt")["stats"])
    assert back == s
    with pytest.raises(KeyError, match="obs_mean"):
        DatasetStats.from_dict({k: v for k, v in d.items() if k != "obs_mean"})


def test_normalisation_and_observation_norm():
    s = DatasetStats.from_dataset(_td())
    x = torch.tensor([[3.0, 1.0], [3.0 + 5.0**0.5, 1.0]])
    torch.testing.assert_close(s.normalize_observation(x), torch.tensor([[0.0, 0.0], [1.0, 0.0]]))
    t = s.observation_norm()
    out = t(TensorDict({"observation": x}, batch_size=[2]))
    torch.testing.assert_close(out["observation"], s.normalize_observation(x))


def test_bad_input():
    td = _td()
    with pytest.raises(KeyError, match="'action'"):
        DatasetStats.from_dataset(td.exclude("action"))
    bad = td.clone()
    bad["observation"][1, 0] = float("nan")
    with pytest.raises(ValueError, match="non-finite values in 'observation'"):
        DatasetStats.from_dataset(bad)
    with pytest.raises(ValueError, match="flat"):
        DatasetStats.from_dataset(td.reshape(2, 2))
