import json
from dataclasses import asdict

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
    with pytest.raises(FileNotFoundError, match="defog ars --env hopper"):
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


def _same_record(a, b):
    for part in ("history", "evals"):
        for k, v in a[part].items():
            if k != "seconds":
                np.testing.assert_array_equal(v, b[part][k], err_msg=f"{part}/{k}")


def test_resume_from_checkpoint_equals_uninterrupted(tmp_path):
    full = train_ars(_tiny_cfg(max_iterations=6), log=lambda *_: None)
    ck = tmp_path / "ars.ckpt.npz"
    first = train_ars(_tiny_cfg(max_iterations=3, checkpoint_every=1), log=lambda *_: None,
                      checkpoint=ck)
    assert ck.is_file() and first["history"]["M"].shape[0] == 4
    lines = []
    rest = train_ars(_tiny_cfg(max_iterations=6), log=lines.append, checkpoint=ck, resume=True)
    assert "resumed" in lines[0] and "iteration 3" in lines[0]
    _same_record(rest, full)
    assert (np.diff(rest["history"]["seconds"]) >= 0).all()  # the clock continues


def test_interrupt_mid_iteration_then_resume_equals_uninterrupted(tmp_path, monkeypatch):
    import torchrl_defog.datasets.ars as ars

    full = train_ars(_tiny_cfg(), log=lambda *_: None)
    ck = tmp_path / "ars.ckpt.npz"
    real = ars.run_episodes
    calls = {"n": 0}

    def flaky(*args, **kw):
        calls["n"] += 1
        if calls["n"] in (3, 5):  # the eval after iteration 2, then iteration 2 itself
            raise KeyboardInterrupt
        return real(*args, **kw)

    monkeypatch.setattr(ars, "run_episodes", flaky)
    part = train_ars(_tiny_cfg(), log=lambda *_: None, checkpoint=ck)  # stops in the eval
    assert len(part["history"]["timesteps"]) == 2 and len(part["evals"]["iteration"]) == 0
    # resuming runs the lost evaluation first (call 4), then stops inside iteration 2 (call 5)
    part = train_ars(_tiny_cfg(), log=lambda *_: None, checkpoint=ck, resume=True)
    assert len(part["history"]["timesteps"]) == 2 and part["evals"]["iteration"].tolist() == [2]
    monkeypatch.setattr(ars, "run_episodes", real)
    rest = train_ars(_tiny_cfg(), log=lambda *_: None, checkpoint=ck, resume=True)
    _same_record(rest, full)


def test_resume_refuses_another_runs_checkpoint(tmp_path):
    ck = tmp_path / "ars.ckpt.npz"
    train_ars(_tiny_cfg(max_iterations=2), log=lambda *_: None, checkpoint=ck)
    with pytest.raises(ValueError, match=r"step_size.*\(0\.01, 0\.5\)"):
        train_ars(_tiny_cfg(step_size=0.5), log=lambda *_: None, checkpoint=ck, resume=True)
    # max_iterations may change (that is what resuming is for)
    train_ars(_tiny_cfg(max_iterations=3), log=lambda *_: None, checkpoint=ck, resume=True)


def test_action_noise_training_is_deterministic_and_recorded(tmp_path):
    plain = train_ars(_tiny_cfg(), log=lambda *_: None)
    a = train_ars(_tiny_cfg(action_noise=0.3), log=lambda *_: None)
    b = train_ars(_tiny_cfg(action_noise=0.3), log=lambda *_: None)
    _same_record(a, b)
    assert not np.array_equal(a["history"]["M"], plain["history"]["M"])
    sel = {"expert_iteration": 4, "expert_return": 1.0, "medium_iteration": 2,
           "medium_return": 0.5}
    path = save_policies(a, sel, tmp_path / "hopper.npz", command="test")
    rec = load_policy_record("hopper", path)
    assert rec.replay_action_noise == 0.3
    # medium-replay rollouts carry the trainer's action noise: actions are no longer the
    # (clipped) linear function of the observation
    r = collect_dataset("hopper", "medium-replay", episodes=2, out=tmp_path, policy_path=path)
    td = load_dataset(r.path)
    ep0 = td[td["episode"] == td["episode"][0]]
    M, mean, std = rec.replay_M[0], rec.replay_mean[0], rec.replay_std[0]
    lin = np.clip(((ep0["observation"].double().numpy() - mean) / std) @ M.T, -1, 1)
    assert np.abs(ep0["action"].double().numpy() - lin).max() > 0.05


def test_select_policies_scores_with_dataset_noise_and_aims_at_the_middle(monkeypatch):
    import torchrl_defog.datasets.ars as ars

    n_it = 40
    # iteration i's policy is recognisable by its matrix: M = i everywhere
    hist = {"M": np.stack([np.full((3, 11), float(i)) for i in range(n_it + 1)]),
            "mean": np.zeros((n_it + 1, 11)), "std": np.ones((n_it + 1, 11))}
    evals = {"iteration": np.arange(5, n_it + 1, 5),
             "return": np.array([100, 300, 350, 420, 500, 900, 1000, 980.0])}
    record = {"config": asdict(_tiny_cfg()), "history": hist, "evals": evals}
    # the "true" noisy score of iteration i: rises to 1000 at 35, 950 at 40
    true = {5: 90, 10: 300, 15: 340, 20: 410, 25: 480, 30: 880, 35: 1000, 40: 950}
    seen = []

    def fake_evaluate(env_id, policy, seeds, n_envs=8, envs=None, action_noise=0.0):
        it = int(policy.M[0, 0])
        seen.append((it, action_noise, len(seeds)))
        return np.full(len(seeds), float(true[it]))

    monkeypatch.setattr(ars, "evaluate", fake_evaluate)
    sel = ars.select_policies(record, log=lambda *_: None)
    assert sel["expert_iteration"] == 35 and sel["expert_return"] == 1000
    # range [333, 500], middle 416.7: iteration 20 (410) beats 15 (340) and 25 (480)
    assert sel["medium_iteration"] == 20 and sel["medium_return"] == 410
    assert all(noise == 0.1 and n == 20 for _, noise, n in seen)
    # the top four evaluations (35, 40, 30, 25) were rescored; 5 (eval 100 < 0.5 * 333) was not
    assert {35, 40, 30, 25} <= {it for it, _, _ in seen} and 5 not in {it for it, _, _ in seen}


def test_reproduce_command_lists_only_what_differs_from_the_preset():
    from torchrl_defog.datasets.ars import ARS_PRESETS, reproduce_command

    cfg = ARS_PRESETS["walker2d"]
    assert reproduce_command(cfg, cfg.max_iterations) == "defog ars --env walker2d"
    cfg = ARSConfig(**{**asdict(cfg), "seed": 3, "action_noise": 0.1, "max_iterations": 3000})
    # a run stopped after 120 iterations is reproduced by --max-iterations 120
    assert reproduce_command(cfg, 120) == (
        "defog ars --env walker2d --seed 3 --max-iterations 120 --action-noise 0.1")


def test_defog_ars_cli_writes_a_policy_file_with_its_command(tmp_path):
    from torchrl_defog.cli import main

    out = tmp_path / "hopper.npz"
    flags = ["--n-directions", "1", "--top-directions", "1", "--max-iterations", "10"]
    main(["ars", "--env", "hopper", *flags, "--out", str(out),
          "--checkpoint", str(tmp_path / "ck.npz")])
    rec = load_policy_record("hopper", out)
    assert rec.meta["command"] == "defog ars --env hopper " + " ".join(flags)
    assert rec.meta["selection_action_noise"] == 0.1 and rec.meta["expert_iteration"] == 10
    assert rec.meta["medium_iteration"] == 5 and rec.replay_M.shape[0] == 5
    # resuming the finished run trains nothing and writes the same policies
    out2 = tmp_path / "again.npz"
    main(["ars", "--env", "hopper", *flags, "--out", str(out2),
          "--checkpoint", str(tmp_path / "ck.npz"), "--resume"])
    np.testing.assert_array_equal(load_policy_record("hopper", out2).expert.M, rec.expert.M)


def test_select_policies_refines_between_evaluations(monkeypatch):
    import torchrl_defog.datasets.ars as ars

    n_it = 30
    hist = {"M": np.stack([np.full((3, 11), float(i)) for i in range(n_it + 1)]),
            "mean": np.zeros((n_it + 1, 11)), "std": np.ones((n_it + 1, 11))}
    evals = {"iteration": np.array([10, 20, 30]), "return": np.array([300, 900, 1000.0])}
    record = {"config": asdict(_tiny_cfg()), "history": hist, "evals": evals}
    # scores jump from 300 (iteration 10) to 900 (20); iteration 14 is the first in the band
    true = {i: 300 + 60 * (i - 10) for i in range(10, 21)} | {30: 1000}

    def fake_evaluate(env_id, policy, seeds, n_envs=8, envs=None, action_noise=0.0):
        return np.full(len(seeds), float(true[int(policy.M[0, 0])]))

    monkeypatch.setattr(ars, "evaluate", fake_evaluate)
    sel = ars.select_policies(record, log=lambda *_: None)
    assert sel["expert_iteration"] == 30
    # band: 416.7 +/- 41.7 -> [375, 458]; 11: 360, 12: 420
    assert sel["medium_iteration"] == 12 and sel["medium_return"] == 420


@pytest.mark.parametrize("kw, match", [
    (dict(action_noise=-0.1), r"action_noise must be a finite std >= 0, got -0\.1"),
    (dict(action_noise=float("nan")), r"action_noise must be a finite std >= 0, got nan"),
    (dict(top_directions=3), r"top_directions must be in \[1, n_directions=2\], got 3"),
])
def test_bad_config_is_named(kw, match):
    with pytest.raises(ValueError, match=match):
        train_ars(_tiny_cfg(**kw), log=lambda *_: None)
