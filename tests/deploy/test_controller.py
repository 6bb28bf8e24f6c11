"""DeFogController against DeFogInferenceWrapper in a FrameDropTransform env, ages, bad input."""
import pytest
import torch

from torchrl_defog.deploy import DeFogController
from torchrl_defog.deploy.controller import episode_actions


def _hopper_env(drop_rate, seed, target, n=None, fill=None):
    """Hopper with FrameDropTransform (and ``fill``, e.g. a PredictedFrameTransform, right after)."""
    from torchrl.envs import Compose, DoubleToFloat, GymEnv, InitTracker, StepCounter, TargetReturn, TransformedEnv

    from torchrl_defog import FrameDropTransform

    base = GymEnv("Hopper-v5") if n is None else __import__("torchrl.envs", fromlist=["SerialEnv"]).SerialEnv(
        n, lambda: GymEnv("Hopper-v5"))
    env = TransformedEnv(base, Compose(
        DoubleToFloat(), StepCounter(), InitTracker(),
        TargetReturn(target, out_keys=["return_to_go"], mode="reduce"),
        FrameDropTransform(drop_rate, in_keys=["observation", "return_to_go"], seed=seed),
        *([] if fill is None else [fill]),
    ))
    env.set_seed(seed)
    return env


def _record(agent, env, steps):
    agent.inference.reset()
    with torch.no_grad():
        return env.rollout(steps, agent.inference, break_when_any_done=False)


def _tiny_agent(path):
    from torchrl_defog.trainers.recipe import load_agent

    return load_agent(path)


def test_controller_equals_inference_wrapper_single(tiny_checkpoint):
    agent = _tiny_agent(tiny_checkpoint)
    target = agent.cfg.target_return
    td = _record(agent, _hopper_env(0.6, 3, target), 40)
    done = td["next", "done"].squeeze(-1)
    T = int(done.nonzero()[0]) + 1 if bool(done.any()) else td.shape[0]
    span = td["drop_span"].squeeze(-1)[:T]
    assert bool((span > 0).any()) and bool((span == 0)[1:].any())  # drops and deliveries
    obs = td["observation"][:T]
    rewards = torch.cat([torch.zeros(1), td["next", "reward"].squeeze(-1)[: T - 1]])
    ctrl = DeFogController.from_checkpoint(tiny_checkpoint)
    actions = episode_actions(ctrl, obs, rewards, span == 0, target)
    torch.testing.assert_close(actions, td["action"][:T], atol=1e-5, rtol=1e-5)
    # the held return-to-go the model saw is the env's
    torch.testing.assert_close(ctrl.held_return_to_go, td["return_to_go"][T - 1].reshape(1))


def test_controller_equals_inference_wrapper_batched(tiny_checkpoint):
    agent = _tiny_agent(tiny_checkpoint)
    target = agent.cfg.target_return
    n = 3
    td = _record(agent, _hopper_env(0.5, 5, target, n=n), 25)  # [n, T]
    done = td["next", "done"].squeeze(-1).any(0)
    T = int(done.nonzero()[0]) + 1 if bool(done.any()) else td.shape[1]
    ctrl = DeFogController.from_checkpoint(tiny_checkpoint)
    out = [ctrl.reset(td["observation"][:, 0], target)]
    for t in range(1, T):
        delivered = td["drop_span"][:, t, 0] == 0
        out.append(ctrl.act(td["observation"][:, t], td["next", "reward"][:, t - 1, 0], delivered=delivered))
    torch.testing.assert_close(torch.stack(out, 1), td["action"][:, :T], atol=1e-5, rtol=1e-5)


def _small_controller(head="deterministic", max_drop_span=8, K=4):
    from torchrl_defog.modules import DeFogActor, OnlineDeFogActor, make_defog_policy

    cls = DeFogActor if head == "deterministic" else OnlineDeFogActor
    cfg = cls.default_config()
    cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 16, 1, 1, 32
    torch.manual_seed(0)
    net = cls(3, 2, cfg, max_drop_span=max_drop_span).eval()
    return DeFogController(make_defog_policy(net), context_len=K), net


def test_ages_hand_computed():
    ctrl, _ = _small_controller()
    o = [torch.full((3,), float(i)) for i in range(8)]
    ctrl.reset(o[0], 10.0)                     # step 0, cum reward before step k: 0,1,3,6,...
    ctrl.act(o[1], 1.0)                        # step 1: on time
    assert ctrl.drop_span.tolist() == [0] and ctrl.held_return_to_go.tolist() == [9.0]
    ctrl.act(None, 2.0)                        # step 2: lost
    assert ctrl.drop_span.tolist() == [1] and ctrl.held_return_to_go.tolist() == [9.0]
    ctrl.act(o[1], 3.0, age=2)                 # step 3: frame 1 again (not newer: age 2 = span 1 + 1)
    assert ctrl.drop_span.tolist() == [2]
    ctrl.act(o[2], 4.0, age=2)                 # step 4: frame 2, two steps late: rtg at step 2 = 10 - 3
    assert ctrl.drop_span.tolist() == [2] and ctrl.held_return_to_go.tolist() == [7.0]
    ctrl.act(o[1], 5.0, age=4)                 # step 5: an older frame than held: ignored
    assert ctrl.drop_span.tolist() == [3] and ctrl.held_return_to_go.tolist() == [7.0]
    ctrl.act(o[6], 6.0)                        # step 6: on time: rtg = 10 - (1+2+3+4+5+6)
    assert ctrl.drop_span.tolist() == [0] and ctrl.held_return_to_go.tolist() == [-11.0]
    ctx = ctrl.state[0][0]                      # K=4: steps 3..6 held frames 1, 2, 2, 6
    assert ctx[:, 0].tolist() == [1.0, 2.0, 2.0, 6.0]
    assert ctrl.state[3][0, :, 0].tolist() == [2, 2, 3, 0]


def test_late_frame_equals_frame_drop_span():
    """A frame a steps late is, to the model, a drop span of a."""
    ctrl_a, _ = _small_controller()
    ctrl_b, _ = _small_controller()
    obs = torch.randn(6, 3)
    ctrl_a.reset(obs[0], 5.0), ctrl_b.reset(obs[0], 5.0)
    ctrl_a.act(None, 1.0), ctrl_b.act(None, 1.0)
    ctrl_a.act(None, 1.0), ctrl_b.act(None, 1.0)
    a = ctrl_a.act(obs[0], 1.0, age=3)   # frame 0 arriving 3 steps late = the held one, span 3
    b = ctrl_b.act(None, 1.0)            # frame lost: span 3
    torch.testing.assert_close(a, b)
    assert ctrl_a.drop_span.tolist() == ctrl_b.drop_span.tolist() == [3]


def test_gaussian_head_matches_policy_distribution():
    from tensordict import TensorDict

    from torchrl_defog.modules import DeFogInferenceWrapper, make_defog_policy

    ctrl, net = _small_controller("gaussian")
    wrapper = DeFogInferenceWrapper(make_defog_policy(net), inference_context=4)
    obs = torch.randn(7, 2, 3)
    spans = torch.tensor([[0, 0], [1, 0], [2, 1], [0, 0], [1, 1], [0, 2], [1, 0]])
    rtg = torch.tensor([[5.0, 6.0]]).expand(7, 2)
    ours = [ctrl.reset(obs[0], torch.tensor([5.0, 6.0]))]
    for t in range(1, 7):
        ours.append(ctrl.act(obs[t], 0.0, delivered=spans[t] == 0))
    held = obs.clone()
    for t in range(1, 7):
        held[t] = torch.where((spans[t] == 0).unsqueeze(-1), obs[t], held[t - 1])
    ref = []
    for t in range(7):
        td = TensorDict({"observation": held[t], "return_to_go": rtg[t].unsqueeze(-1),
                         "drop_span": spans[t].unsqueeze(-1), "step_count": torch.full((2, 1), t)}, [2])
        ref.append(wrapper(td)["action"])
    torch.testing.assert_close(torch.stack(ours), torch.stack(ref), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("bad, match", [
    (dict(observation=torch.zeros(4)), r"observation must have shape \[3\].*got shape \(4,\)"),
    (dict(age=-1), r"age must be >= 0.*\[-1\]"),
    (dict(age=50), r"age \[50\] is older than the episode"),
    (dict(reward=float("nan")), r"reward must be finite"),
])
def test_bad_input_raises(bad, match):
    ctrl, _ = _small_controller()
    ctrl.reset(torch.zeros(3), 1.0)
    kw = dict(observation=torch.zeros(3), reward=0.0, age=0)
    kw.update(bad)
    with pytest.raises(ValueError, match=match):
        ctrl.act(kw.pop("observation"), **kw)


def test_bad_input_other():
    ctrl, _ = _small_controller()
    with pytest.raises(RuntimeError, match="reset"):
        ctrl.act(torch.zeros(3), 0.0)
    with pytest.raises(ValueError, match=r"\[3\] or \[N, 3\].*got shape \(2, 5\)"):
        ctrl.reset(torch.zeros(2, 5), 1.0)
    ctrl.reset(torch.zeros(2, 3), 1.0)
    with pytest.raises(ValueError, match=r"delivered must be a scalar or \[N\] = \[2\]"):
        ctrl.act(torch.zeros(2, 3), 0.0, delivered=torch.ones(3, dtype=torch.bool))


def test_nan_frame_is_lost_or_raises():
    ctrl, _ = _small_controller()
    ref, _ = _small_controller()
    obs = torch.randn(3)
    ctrl.reset(obs, 1.0), ref.reset(obs, 1.0)
    with pytest.warns(UserWarning, match="NaN/inf"):
        a = ctrl.act(torch.tensor([float("nan"), 0.0, 0.0]), 0.0)
    torch.testing.assert_close(a, ref.act(None, 0.0))
    assert ctrl.nonfinite_frames == 1 and ctrl.drop_span.tolist() == [1]
    strict = DeFogController.__new__(DeFogController)
    strict.__dict__.update(ctrl.__dict__, nonfinite="raise")
    with pytest.raises(ValueError, match="NaN/inf"):
        strict.act(torch.tensor([float("nan"), 0.0, 0.0]), 0.0)


def test_age_above_span_table_is_clamped():
    ctrl, _ = _small_controller(max_drop_span=2)
    ctrl.reset(torch.zeros(3), 10.0)
    for _ in range(5):
        ctrl.act(None, 1.0)
    ctrl.act(torch.ones(3), 1.0, age=4)   # age 4 > table (2): accepted, span clamped in the model
    assert ctrl.clamped_ages == 1 and ctrl.drop_span.tolist() == [4]
    assert ctrl.held_return_to_go.tolist() == [6.0]  # rtg 2 steps back (oldest kept): 10 - 4


def test_checkpoint_for_another_env(tiny_checkpoint):
    with pytest.raises(ValueError, match=r"checkpoint for env 'hopper', expected 'walker2d'"):
        DeFogController.from_checkpoint(tiny_checkpoint, env="walker2d")
    with pytest.raises(ValueError, match=r"observations of size 11.*obs_dim=17"):
        DeFogController.from_checkpoint(tiny_checkpoint, obs_dim=17)


def test_cumulative_reward_in_the_frame():
    """A frame that carries the true cumulative reward gets its return-to-go from it."""
    ctrl, _ = _small_controller()
    ref, _ = _small_controller()
    obs = torch.randn(5, 3)
    ctrl.reset(obs[0], 10.0), ref.reset(obs[0], 10.0)
    for t, r in ((1, 1.0), (2, 2.0)):
        ref.act(obs[t], r)
        ctrl.act(None, 0.0)                      # the operator saw no rewards, only lost frames
    a = ctrl.act(obs[3], 0.0, cumulative_reward=6.0)
    b = ref.act(obs[3], 3.0)
    assert ctrl.held_return_to_go.tolist() == ref.held_return_to_go.tolist() == [4.0]
    assert ctrl.drop_span.tolist() == [0]
    with pytest.raises(ValueError, match="cumulative_reward must be finite"):
        ctrl.act(obs[4], 0.0, cumulative_reward=float("inf"))
    assert a.shape == b.shape
