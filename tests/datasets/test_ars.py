import json

import numpy as np
import pytest

from torchrl_defog.datasets.ars import ARSConfig, LinearPolicy, save_policies, train_ars
from torchrl_defog.datasets.generate import collect_dataset
from torchrl_defog.datasets.policies import load_policy_record
from torchrl_defog.data.minari import load_dataset


def _tiny_cfg(**kw):
    kw = dict(n_directions=2, top_directions=1, max_iterations=4, eval_every=2,
              eval_episodes=1) | kw
    return ARSConfig("hopper", **kw)


def test_linear_policy_formula():
    M = np.array([[1.0, -2.0]])
    pol = LinearPolicy(M, mean=np.array([1.0, 1.0]), std=np.array([2.0, 0.5]))
    np.testing.assert_allclose(pol(np.array([[3.0, 2.0]])), [[1.0 - 4.0]])


def test_train_is_deterministic_and_records_history():
    a = train_ars(_tiny_cfg(), log=lambda *_: None)
    b = train_ars(_tiny_cfg(), log=lambda *_: None)
    h = a["history"]
    assert h["M"].shape == (5, 3, 11)  # the policy of each iteration, plus the final one
    assert not np.allclose(h["M"][0], h["M"][-1])  # it moved
    assert (h["M"][0] == 0).all() and (h["std"][0] == 1).all()
    np.testing.assert_array_equal(h["M"], b["history"]["M"])
    assert a["evals"]["iteration"].tolist() == [2, 4]
    c = train_ars(_tiny_cfg(seed=1), log=lambda *_: None)
    assert not np.array_equal(c["history"]["M"], h["M"])


def test_saved_policy_file_drives_generation(tmp_path):
    rec = train_ars(_tiny_cfg(), log=lambda *_: None)
    sel = {"expert_iteration": 4, "expert_return": 1.0, "medium_iteration": 2,
           "medium_return": 0.5}
    path = save_policies(rec, sel, tmp_path / "hopper.npz", command="test")
    loaded = load_policy_record("hopper", path)
    np.testing.assert_allclose(loaded.expert.M, rec["history"]["M"][4], rtol=1e-6)
    assert loaded.replay_M.shape == (2, 3, 11)  # iterations before medium
    assert loaded.replay_episodes_per_iteration == 4 and loaded.meta["command"] == "test"
    r = collect_dataset("hopper", "medium-replay", episodes=3, out=tmp_path, policy_path=path)
    assert load_dataset(r.path).numel() == r.transitions
    assert json.dumps(loaded.meta)  # JSON metadata


def test_missing_policy_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="python -m torchrl_defog.datasets.ars --env hopper"):
        load_policy_record("hopper", tmp_path / "none.npz")


def test_interrupt_keeps_complete_iterations():
    calls = []

    def log(msg):
        calls.append(msg)
        if len(calls) == 1:  # the first evaluation line, after iteration 2
            raise KeyboardInterrupt

    rec = train_ars(_tiny_cfg(), log=log)
    h = rec["history"]
    assert len(h["timesteps"]) == 2 and h["M"].shape[0] == 3
    full = train_ars(_tiny_cfg(), log=lambda *_: None)["history"]
    np.testing.assert_array_equal(h["M"], full["M"][:3])
    assert "interrupted" in calls[-1]


def test_reselect_medium_keeps_the_file_consistent(tmp_path):
    from torchrl_defog.datasets.ars import reselect_medium

    rec = train_ars(_tiny_cfg(max_iterations=6), log=lambda *_: None)
    sel = {"expert_iteration": 6, "expert_return": 1.0, "medium_iteration": 4,
           "medium_return": 0.5}
    path = save_policies(rec, sel, tmp_path / "hopper.npz", command="test")
    meta = reselect_medium(path, episodes=1, grid=4, log=lambda *_: None)
    loaded = load_policy_record("hopper", path)
    it = meta["medium_iteration"]
    assert it <= 4 and loaded.replay_M.shape[0] == it
    np.testing.assert_allclose(loaded.medium.M, rec["history"]["M"][it], rtol=1e-6)
    assert loaded.meta["selection_action_noise"] == 0.1
