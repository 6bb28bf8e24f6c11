"""DeFogController with a predictor: action for action equal to PredictedFrameTransform, late frames
rolled forward through the actions sent since, bad predictors."""
import functools

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrl_defog.deploy import DeFogController
from torchrl_defog.deploy.controller import episode_actions
from torchrl_defog.modules import DynamicsModel

from .test_controller import _hopper_env, _record, _tiny_agent


def _hopper_model(seed=0) -> DynamicsModel:
    """A random model for Hopper (11, 3): predictions far enough from the held frame to matter."""
    torch.manual_seed(seed)
    return DynamicsModel(11, 3, hidden=32, depth=2, ensemble_size=2).eval()


def _predicted_env(model, drop_rate, seed, target, n=None, zero_span=False):
    from torchrl_defog.envs import PredictedFrameTransform

    return _hopper_env(drop_rate, seed, target, n=n, fill=PredictedFrameTransform(model, zero_span=zero_span))


@pytest.mark.parametrize("zero_span", [False, True])
def test_controller_equals_predicted_frame_transform(tiny_checkpoint, zero_span):
    agent = _tiny_agent(tiny_checkpoint)
    target = agent.cfg.target_return
    model = _hopper_model()
    td = _record(agent, _predicted_env(model, 0.6, 3, target, zero_span=zero_span), 40)
    done = td["next", "done"].squeeze(-1)
    T = int(done.nonzero()[0]) + 1 if bool(done.any()) else td.shape[0]
    delivered = ~td["frame_dropped"].squeeze(-1)[:T]
    assert bool((~delivered).any()) and bool(delivered[1:].any())
    assert bool((td["drop_span"][:T] == 0).all()) == zero_span
    obs = td["observation"][:T]   # the true frame where delivered (a lost one's values are ignored)
    rewards = torch.cat([torch.zeros(1), td["next", "reward"].squeeze(-1)[: T - 1]])
    ctrl = DeFogController.from_checkpoint(tiny_checkpoint, predictor=model, zero_span=zero_span)
    actions = episode_actions(ctrl, obs, rewards, delivered, target)
    torch.testing.assert_close(actions, td["action"][:T], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(ctrl.estimate, obs[T - 1:T], atol=1e-5, rtol=1e-5)
    # the fill changes the actions: the held-frame controller does not give the env's
    held = episode_actions(DeFogController.from_checkpoint(tiny_checkpoint), obs, rewards, delivered, target)
    assert not torch.allclose(held, td["action"][:T], atol=1e-3)


def test_controller_equals_predicted_frame_transform_batched(tiny_checkpoint):
    agent = _tiny_agent(tiny_checkpoint)
    target = agent.cfg.target_return
    model = _hopper_model(1)
    n = 3
    td = _record(agent, _predicted_env(model, 0.5, 5, target, n=n), 25)  # [n, T]
    done = td["next", "done"].squeeze(-1).any(0)
    T = int(done.nonzero()[0]) + 1 if bool(done.any()) else td.shape[1]
    delivered = ~td["frame_dropped"].squeeze(-1)
    ctrl = DeFogController.from_checkpoint(tiny_checkpoint, predictor=model)
    out = [ctrl.reset(td["observation"][:, 0], target)]
    for t in range(1, T):
        out.append(ctrl.act(td["observation"][:, t], td["next", "reward"][:, t - 1, 0], delivered=delivered[:, t]))
    assert bool((~delivered[:, 1:T]).any())
    torch.testing.assert_close(torch.stack(out, 1), td["action"][:, :T], atol=1e-5, rtol=1e-5)


def _small(max_drop_span=3, K=4, n_robots=None):
    from torchrl_defog.modules import DeFogActor, make_defog_policy

    cfg = DeFogActor.default_config()
    cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 16, 1, 1, 32
    torch.manual_seed(0)
    net = DeFogActor(3, 2, cfg, max_drop_span=max_drop_span).eval()
    model = DynamicsModel(3, 2, hidden=16, depth=2, ensemble_size=3).eval()
    return DeFogController(make_defog_policy(net), context_len=K, predictor=model), model


def test_late_frames_rolled_through_the_actions_since():
    """Three robots in one call: on time, 2 steps late, lost; then a frame 3 steps late."""
    ctrl, model = _small(max_drop_span=8)
    g = torch.Generator().manual_seed(0)
    frames = torch.randn(8, 3, 3, generator=g)
    sent = [ctrl.reset(frames[0], 5.0)]                                    # step 0
    sent.append(ctrl.act(frames[1], 1.0))                                  # step 1: on time
    sent.append(ctrl.act(None, 1.0))                                       # step 2: all lost
    previous = ctrl.estimate
    sent.append(ctrl.act(frames[3], 1.0, age=torch.tensor([0, 2, 0]),
                         delivered=torch.tensor([True, True, False])))     # step 3
    acts = torch.stack(sent)                                               # [t, robot, A]
    est = ctrl.estimate
    torch.testing.assert_close(est[0], frames[3, 0])
    torch.testing.assert_close(est[1], model.rollout(frames[3, 1], acts[1:3, 1])[-1])  # actions of steps 1, 2
    torch.testing.assert_close(est[2], model.predict(previous[2:3], acts[2, 2:3])[0][0])
    assert ctrl.drop_span.tolist() == [0, 2, 2]
    for _ in range(2):
        sent.append(ctrl.act(None, 1.0))                                   # steps 4, 5
    sent.append(ctrl.act(frames[6], 1.0, age=3))                           # step 6: frame of step 3
    acts = torch.stack(sent)
    torch.testing.assert_close(ctrl.estimate, model.rollout(frames[6], acts[3:6].transpose(0, 1))[:, -1])
    assert ctrl.drop_span.tolist() == [3, 3, 3]


@functools.lru_cache(maxsize=1)
def _cached_small():
    return _small(max_drop_span=3)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.booleans(), st.integers(0, 7)), min_size=1, max_size=12))
def test_estimate_matches_a_per_step_reference(steps):
    """Any pattern of lost / late frames (ages past the 4 actions kept included) gives the
    estimate of a per-step reference: taken frames rolled through min(age, 4) actions, the rest
    one step from the previous estimate."""
    ctrl, model = _cached_small()
    history = ctrl.step_module.history
    g = torch.Generator().manual_seed(len(steps))
    frames = torch.randn(len(steps) + 1, 3, generator=g)
    actions = [ctrl.reset(frames[0], 5.0)]
    est, span = frames[0], 0
    for t, (delivered, age) in enumerate(steps, start=1):
        age = min(age, t)
        actions.append(ctrl.act(frames[t] if delivered else None, 1.0, age=age))
        if delivered and age <= span + 1:
            span, k = age, min(age, history)
            est = frames[t] if k == 0 else model.rollout(frames[t], torch.stack(actions[t - k:t]))[-1]
        else:
            span += 1
            est = model.predict(est.unsqueeze(0), actions[t - 1].unsqueeze(0))[0][0]
        torch.testing.assert_close(ctrl.estimate[0], est, atol=1e-5, rtol=1e-5)
        assert ctrl.drop_span.tolist() == [span]


def test_zero_span_feeds_span_zero_and_keeps_the_held_span():
    from torchrl_defog.modules import DeFogActor, make_defog_policy

    cfg = DeFogActor.default_config()
    cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 16, 1, 1, 32
    net = DeFogActor(3, 2, cfg, max_drop_span=8).eval()
    ctrl = DeFogController(make_defog_policy(net), context_len=4, predictor=DynamicsModel(3, 2, hidden=8, depth=1),
                           zero_span=True)
    ctrl.reset(torch.zeros(3), 5.0)
    ctrl.act(None, 1.0)
    ctrl.act(torch.ones(3), 1.0, age=1)
    assert ctrl.drop_span.tolist() == [1]                           # the held frame's age
    assert ctrl.state[3][0, :, 0].tolist() == [0, 0, 0, 0]          # what the model was fed


def test_predictor_from_a_checkpoint_file(tmp_path):
    ctrl, model = _small()
    path = model.save(tmp_path / "dynamics.pt")
    net = ctrl.step_module.net
    from torchrl_defog.modules import make_defog_policy

    other = DeFogController(make_defog_policy(net), context_len=4, predictor=path)
    obs = torch.randn(6, 3)
    delivered = torch.tensor([True, False, True, False, False, True])
    torch.testing.assert_close(episode_actions(other, obs, torch.ones(6), delivered, 5.0, ages=[0, 0, 1, 0, 0, 2]),
                               episode_actions(ctrl, obs, torch.ones(6), delivered, 5.0, ages=[0, 0, 1, 0, 0, 2]))


def test_bad_predictors(tiny_checkpoint, tmp_path):
    from torchrl_defog.errors import CheckpointError

    with pytest.raises(ValueError, match=r"predictor takes observations of size 17 and actions of size 6, "
                                         r"the policy observations of size 11 and actions of size 3"):
        DeFogController.from_checkpoint(tiny_checkpoint, predictor=DynamicsModel(17, 6, hidden=8, depth=1))
    with pytest.raises(ValueError, match="zero_span=True .* needs a predictor"):
        DeFogController.from_checkpoint(tiny_checkpoint, zero_span=True)
    with pytest.raises(FileNotFoundError, match="no dynamics-model checkpoint at .*missing.pt"):
        DeFogController.from_checkpoint(tiny_checkpoint, predictor=tmp_path / "missing.pt")
    with pytest.raises(CheckpointError, match="is not a dynamics-model checkpoint"):
        DeFogController.from_checkpoint(tiny_checkpoint, predictor=tiny_checkpoint)
    with pytest.raises(TypeError, match="predictor must be a DynamicsModel or the path"):
        DeFogController.from_checkpoint(tiny_checkpoint, predictor=torch.nn.Linear(11, 11))
