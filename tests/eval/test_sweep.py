import gymnasium as gym
import numpy as np
import pytest
import torch

from torchrl_defog import BernoulliDrop, MarkovDrop
from torchrl_defog.eval import DropRateSweep, evaluate_drop_rates, plot_drop_curves, aggregate_seeds


def obs_policy(td):
    """Elementwise (no batched reductions), so results are bit-identical whatever the batch."""
    obs = td["observation"]
    td["action"] = torch.tanh(3.0 * obs[..., :3] - obs[..., 3:6])
    return td


def falling_policy(td):
    td["action"] = torch.ones(*td.batch_size, 3)
    return td


def test_undropped_returns_equal_plain_gymnasium():
    sweep = evaluate_drop_rates(obs_policy, "hopper", drop_rates=[0.0], episodes=3, seed=5,
                                max_steps=200, progress=False)
    for ep in sweep.episodes:
        env = gym.make("Hopper-v5")
        env.reset(seed=5 + ep["episode"])
        obs, _ = env.reset()  # the sweep's first reset continues the seeded RNG
        total, n = 0.0, 0
        for _ in range(200):
            a = np.tanh(3.0 * obs[:3].astype(np.float32) - obs[3:6].astype(np.float32))
            obs, r, term, trunc, _ = env.step(a)
            total += float(np.float32(r))
            n += 1
            if term or trunc:
                break
        assert ep["length"] == n
        assert ep["return"] == pytest.approx(total, rel=1e-5)


def test_each_episode_counted_once_to_its_end():
    # episodes end at different times (falls); each is counted to its own end only
    sweep = evaluate_drop_rates(falling_policy, "hopper", drop_rates=[0.0, 0.9], episodes=3,
                                max_steps=300, progress=False)
    lengths = [e["length"] for e in sweep.episodes]
    assert all(0 < n < 300 for n in lengths)
    assert len(set(lengths)) > 1
    assert len(sweep.episodes) == 6


def test_batch_independence():
    big = evaluate_drop_rates(obs_policy, "hopper", drop_rates=[0.0, 0.5, 0.9], episodes=3, seed=1,
                              max_steps=120, progress=False)
    alone = evaluate_drop_rates(obs_policy, "hopper", drop_rates=[0.5], episodes=3, seed=1,
                                max_steps=120, progress=False)
    chunked = evaluate_drop_rates(obs_policy, "hopper", drop_rates=[0.0, 0.5, 0.9], episodes=3, seed=1,
                                  max_steps=120, progress=False, chunk_size=2)
    sub = [e for e in big.episodes if e["drop_rate"] == 0.5]
    assert [e["return"] for e in sub] == [e["return"] for e in alone.episodes]
    assert [e["return"] for e in big.episodes] == [e["return"] for e in chunked.episodes]
    # dropping changes what the agent sees, hence the returns
    r0 = [e["return"] for e in big.episodes if e["drop_rate"] == 0.0]
    r9 = [e["return"] for e in big.episodes if e["drop_rate"] == 0.9]
    assert r0 != r9


def test_deterministic_and_seed_dependent():
    a = evaluate_drop_rates(obs_policy, "hopper", drop_rates=[0.7], episodes=2, seed=3, max_steps=80, progress=False)
    b = evaluate_drop_rates(obs_policy, "hopper", drop_rates=[0.7], episodes=2, seed=3, max_steps=80, progress=False)
    c = evaluate_drop_rates(obs_policy, "hopper", drop_rates=[0.7], episodes=2, seed=4, max_steps=80, progress=False)
    assert a.episodes == b.episodes
    assert [e["return"] for e in a.episodes] != [e["return"] for e in c.episodes]


def test_markov_conditions_and_summary(tmp_path):
    sweep = evaluate_drop_rates(
        obs_policy, "hopper", drop_rates=[BernoulliDrop(0.0), MarkovDrop(0.2, 0.8), MarkovDrop(0.5, 0.9)],
        episodes=2, max_steps=40, progress=False, agent="probe",
    )
    rows = sweep.summary()
    assert [r["episodes"] for r in rows] == [2, 2, 2]
    # mixed kinds of process run in one batched env, still batch-independent
    alone = evaluate_drop_rates(obs_policy, "hopper", drop_rates=[MarkovDrop(0.5, 0.9)], episodes=2,
                                max_steps=40, progress=False)
    assert [e["return"] for e in sweep.episodes[4:]] == [e["return"] for e in alone.episodes]
    assert rows[1]["drop_rate"] == pytest.approx(MarkovDrop(0.2, 0.8).drop_rate)
    assert rows[0]["normalized_mean"] == pytest.approx(sweep.normalise(rows[0]["return_mean"]))
    sweep.to_csv(tmp_path / "s.csv")
    back = DropRateSweep.from_json(sweep.to_json(tmp_path / "s.json"))
    assert back.episodes == sweep.episodes
    png = plot_drop_curves(aggregate_seeds(rows), tmp_path / "p.png")
    assert png.stat().st_size > 1000


@pytest.mark.parametrize("kw, match", [
    ({"drop_rates": [1.5]}, "drop_rate"),
    ({"episodes": 0}, "episodes"),
    ({"target_return": -10.0}, "target_return"),
    ({"env": "pong"}, "unknown env"),
])
def test_bad_input(kw, match):
    args = dict(drop_rates=[0.0], episodes=1, max_steps=5, progress=False)
    args.update(kw)
    env = args.pop("env", "hopper")
    with pytest.raises(ValueError, match=match):
        evaluate_drop_rates(obs_policy, env, **args)


def test_eval_env_sub_envs_draw_their_own_streams():
    # the eval env batches many episodes of one rate: they must not drop in lockstep (the
    # authors' shared-draw defect, and the pitfall of same-seed copies in batched workers)
    from torchrl_defog.eval.sweep import make_eval_env

    env = make_eval_env("Hopper-v5", [0, 1, 2, 3], processes=[BernoulliDrop(0.5)] * 4,
                        stream_ids=[10, 11, 12, 13], target_return=3600.0, seed=0, max_steps=40)
    try:
        td = env.reset()
        rows = []
        for _ in range(30):
            td["action"] = torch.zeros(4, 3)
            out, td = env.step_and_maybe_reset(td)
            rows.append(out["next", "frame_dropped"].reshape(4))
        pattern = torch.stack(rows, 1).tolist()
        assert len({tuple(p) for p in pattern}) == 4
    finally:
        env.close()


def _sync_vector_factory(env_id):
    """The pre-ShardedVectorEnv base env: one gymnasium SyncVectorEnv in this process."""
    def factory(env_seeds):
        from torchrl.envs.libs.gym import GymWrapper

        vec = gym.vector.SyncVectorEnv([lambda: gym.make(env_id) for _ in env_seeds],
                                       autoreset_mode=gym.vector.AutoresetMode.DISABLED)
        vec.reset(seed=[int(s) for s in env_seeds])
        return GymWrapper(vec)
    return factory


def test_workers_give_identical_results_equal_to_the_serial_sync_vector_env():
    kw = dict(drop_rates=[0.0, 0.5, 0.9], episodes=3, seed=2, max_steps=150, progress=False)
    ref = evaluate_drop_rates(obs_policy, "hopper", env_factory=_sync_vector_factory("Hopper-v5"), **kw)
    for workers in (1, 2, 3):
        got = evaluate_drop_rates(obs_policy, "hopper", workers=workers, **kw)
        assert [(e["return"], e["length"]) for e in got.episodes] == [(e["return"], e["length"]) for e in ref.episodes]
    lengths = [e["length"] for e in ref.episodes]
    assert len(set(lengths)) > 1  # some episodes end early: switched off, not stepped
    with pytest.raises(ValueError, match="workers"):
        evaluate_drop_rates(obs_policy, "hopper", workers=0, **kw)


def test_sharded_vector_env_skips_inactive_and_reports_a_lost_worker():
    from torchrl_defog.envs.vector import ShardedVectorEnv

    env = ShardedVectorEnv("Hopper-v5", seeds=[0, 1, 2, 3], workers=2)
    try:
        obs, _ = env.reset()
        env.set_active(np.array([True, False, True, False]))
        nxt, rew, term, trunc, _ = env.step(np.full((4, 3), 0.5))
        assert (nxt[[1, 3]] == obs[[1, 3]]).all() and (rew[[1, 3]] == 0).all()
        assert not (nxt[[0, 2]] == obs[[0, 2]]).all()
        env._procs[0].kill()
        env._procs[0].join()
        with pytest.raises(RuntimeError, match="worker 1 died"):
            env.step(np.zeros((4, 3)))
    finally:
        env.close()
    with pytest.raises(ValueError, match="workers must be >= 1"):
        ShardedVectorEnv("Hopper-v5", seeds=[0], workers=0)


def test_plot_drop_grid_layout_and_errors(tmp_path):
    from torchrl_defog.eval import plot_drop_grid

    rows = [{"agent": a, "env": e, "drop_rate": d, "normalized_mean": 10.0 * d, "normalized_sem": float("nan")}
            for a in ("DeFog", "DT") for e in ("a", "b") for d in (0.0, 0.5)]
    # a panel without rows stays empty, a missing agent is skipped, NaN errors draw no band
    png = plot_drop_grid(rows, tmp_path / "g.png", panels=["a", "b", "c", "d"], agents=["DT", "DeFog", "TD3+BC"], ncols=3)
    assert png.stat().st_size > 1000
    with pytest.raises(ValueError, match="no rows"):
        plot_drop_grid([], tmp_path / "x.png")
    with pytest.raises(ValueError, match="ncols must be >= 1"):
        plot_drop_grid(rows, tmp_path / "x.png", ncols=0)


def test_the_sweep_records_the_process_read_back_from_its_env(tmp_path, monkeypatch):
    from torchrl_defog.eval import sweep as sweep_module

    rates = [0.0, 0.5, MarkovDrop(0.2, 0.6)]
    sweep = evaluate_drop_rates(obs_policy, "hopper", drop_rates=rates, episodes=2, max_steps=10, progress=False,
                                chunk_size=4)  # two env groups: each one is read back
    assert sweep.drop_processes == {
        "0": {"type": "bernoulli", "p": 0.0}, "0.5": {"type": "bernoulli", "p": 0.5},
        "MarkovDrop(p_keep_to_drop=0.2, p_drop_to_drop=0.6)": {"type": "markov", "p_keep_to_drop": 0.2,
                                                               "p_drop_to_drop": 0.6},
    }
    assert DropRateSweep.from_json(sweep.to_json(tmp_path / "s.json")).drop_processes == sweep.drop_processes
    # an env that applied another process than the one asked for is never reported
    monkeypatch.setattr(sweep_module, "_applied_processes", lambda env: [BernoulliDrop(0.8)] * env.batch_size[0])
    with pytest.raises(RuntimeError, match=r"^the evaluation env applies \{'type': 'bernoulli', 'p': 0\.8\} where "
                                           r"the sweep asked for \{'type': 'bernoulli', 'p': 0\.5\}$"):
        evaluate_drop_rates(obs_policy, "hopper", drop_rates=[0.5], episodes=1, max_steps=5, progress=False)
