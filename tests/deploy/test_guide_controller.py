"""The remote-control guide's controller example (docs/guides/remote.md includes the code between
the ``[guide]`` markers as it is here), run against a real Hopper on a tiny checkpoint."""
from __future__ import annotations

import shutil

import torch


def test_guide_controller_example(tiny_checkpoint, tmp_path, monkeypatch):
    (tmp_path / "runs" / "defog").mkdir(parents=True)
    shutil.copy(tiny_checkpoint, tmp_path / "runs" / "defog" / "final.pt")
    monkeypatch.chdir(tmp_path)
    # [guide] start
    import gymnasium as gym

    from torchrl_defog.deploy import DeFogController

    # weights-only load of a `defog train` checkpoint; the env it was trained for is checked
    ctrl = DeFogController.from_checkpoint("runs/defog/final.pt", env="hopper")
    robot = gym.make("Hopper-v5")
    obs, _ = robot.reset(seed=0)
    # step 0: [obs_dim] -> [act_dim], at the checkpoint's target return
    action = ctrl.reset(obs)
    obs, reward, *_ = robot.step(action.numpy())
    # a delivered frame; reward: the true reward of the last action
    action = ctrl.act(obs, reward)
    obs, reward, *_ = robot.step(action.numpy())
    # lost: the held frame and return-to-go, drop span + 1
    action = ctrl.act(None, reward)
    obs, reward, *_ = robot.step(action.numpy())
    # the newest frame that arrived is 2 steps old: drop span 2
    action = ctrl.act(obs, reward, age=2)
    obs, reward, *_ = robot.step(action.numpy())
    # a frame that carries its own cumulative reward (a remote robot puts it in the packet)
    action = ctrl.act(obs, reward, cumulative_reward=3.0)
    # N robots: ctrl.reset(obs [N, obs_dim]); ctrl.act(obs [N, obs_dim], reward [N],
    # delivered=mask [N])
    # [guide] end
    assert action.shape == (3,) and bool(torch.isfinite(action).all())
    assert ctrl.held_return_to_go.shape == (1,)
