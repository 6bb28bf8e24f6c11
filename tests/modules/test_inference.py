import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, StepCounter, TargetReturn, TransformedEnv

from torchrl_defog.drop import drop_spans
from torchrl_defog.modules import DeFogActor, DeFogInferenceWrapper, OnlineDeFogActor, make_defog_policy

from ._toy_env import ToyEnv
from ._tiny import tiny_config

OBS, ACT, K, TARGET = 3, 2, 5, 50.0


def _policy(net_cls=DeFogActor, **kw):
    torch.manual_seed(0)
    net = net_cls(OBS, ACT, tiny_config(), max_drop_span=10, max_timestep=64, rtg_scale=10.0, **kw).eval()
    return make_defog_policy(net)


def _record(wrapper):
    records = []
    wrapper.register_forward_hook(lambda mod, args, out: records.append(mod.context().clone()))
    return records


def test_inference_context_equals_training_window_in_frame_drop_pipeline():
    FrameDropTransform = pytest.importorskip("torchrl_defog.envs").FrameDropTransform
    lengths = [7, 11, 4]
    env = TransformedEnv(ToyEnv(lengths), Compose(
        StepCounter(),
        TargetReturn(TARGET, out_keys=["return_to_go"], mode="reduce"),
        FrameDropTransform(0.5, in_keys=["observation", "return_to_go"], seed=1),
    ))
    policy = _policy()
    wrapper = DeFogInferenceWrapper(policy, inference_context=K)
    records = _record(wrapper)
    with torch.no_grad():
        data = env.rollout(26, wrapper, break_when_any_done=False)
    assert len(records) == 26
    net = policy.module[0].module
    n_checked = 0
    for i, length in enumerate(lengths):
        steps = data[i]
        starts = (steps["step_count"].squeeze(-1) == 0).nonzero().squeeze(-1).tolist() + [steps.shape[0]]
        for ep, (a, b) in enumerate(zip(starts[:-1], starts[1:])):
            e = steps[a:b]
            T = b - a
            dropped = e["frame_dropped"].squeeze(-1)
            span = drop_spans(dropped)
            assert torch.equal(span, e["drop_span"].squeeze(-1))
            obs_true = ToyEnv.true_obs(torch.arange(T), i, ep)
            rewards = e["next", "reward"].squeeze(-1)
            rtg_true = TARGET - torch.cat([torch.zeros(1), rewards.cumsum(0)[:-1]])
            src = torch.arange(T) - span  # training-time construction: state / rtg at i - k_i
            window_obs, window_rtg = obs_true[src], rtg_true[src].unsqueeze(-1)
            for t in range(T):
                ctx = records[a + t][i]
                lo, n = max(0, t - K + 1), min(t + 1, K)
                assert int(ctx["position"]) == n - 1
                assert ctx["mask"].tolist() == [j < n for j in range(K)]
                torch.testing.assert_close(ctx["observation"][:n], window_obs[lo:t + 1])
                torch.testing.assert_close(ctx["return_to_go"][:n], window_rtg[lo:t + 1])
                assert ctx["drop_span"][:n].squeeze(-1).tolist() == span[lo:t + 1].tolist()
                assert ctx["timestep"][:n].squeeze(-1).tolist() == list(range(lo, t + 1))
                # past actions are the ones taken; the current slot is zero (and unseen)
                torch.testing.assert_close(ctx["action"][:n - 1], e["action"][lo:t])
                assert not ctx["action"][n - 1].any()
                # the action taken equals the model on the right-padded training window
                pad = K - n
                win = dict(
                    observation=window_obs[lo:t + 1], action=e["action"][lo:t + 1], return_to_go=window_rtg[lo:t + 1],
                    drop_span=span[lo:t + 1, None], timestep=torch.arange(lo, t + 1)[:, None],
                )
                win = {k: torch.cat([v, torch.zeros(pad, *v.shape[1:], dtype=v.dtype)]) for k, v in win.items()}
                with torch.no_grad():
                    expected = torch.tanh(net(**{k: v[None] for k, v in win.items()}))[0, n - 1]
                torch.testing.assert_close(e["action"][t], expected)
                n_checked += 1
    assert n_checked == 26 * 3
    assert int(data["drop_span"].max()) >= 2 and (data["step_count"] == 0).sum() > 3


def _step_td(batch, t, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict({
        "observation": torch.randn(*batch, OBS, generator=g),
        "return_to_go": torch.randn(*batch, 1, generator=g),
        "drop_span": torch.randint(0, 3, (*batch, 1), generator=g),
        "step_count": torch.as_tensor(t).expand(*batch, 1).clone(),
    }, batch)


@pytest.mark.parametrize("batch", [(), (1,), (2, 3)])
def test_batch_shapes_and_online_actor(batch):
    for cls in (DeFogActor, OnlineDeFogActor):
        wrapper = DeFogInferenceWrapper(_policy(cls), inference_context=K)
        for t in range(K + 2):
            out = wrapper(_step_td(batch, t, seed=t))
            assert out["action"].shape == (*batch, ACT)
        assert wrapper.context()["observation"].shape == (max(1, torch.Size(batch).numel()), K, OBS)


def test_resets_per_sub_env_and_is_init():
    wrapper = DeFogInferenceWrapper(_policy(), inference_context=K)
    for t in range(7):
        wrapper(_step_td((3,), t, seed=t))
    td = _step_td((3,), 7, seed=99)
    td["step_count"][1] = 0  # sub-env 1 reset
    wrapper(td)
    ctx = wrapper.context()
    assert ctx["position"].tolist() == [K - 1, 0, K - 1]
    assert ctx["mask"].sum(-1).tolist() == [K, 1, K]
    torch.testing.assert_close(ctx["observation"][1, 0], td["observation"][1])
    # the other sub-envs rolled: their last slot is the new step, the one before the previous
    torch.testing.assert_close(ctx["observation"][0, K - 1], td["observation"][0])
    # is_init also restarts a context (e.g. an env without StepCounter)
    td = _step_td((3,), 8, seed=5)
    td["is_init"] = torch.tensor([[True], [False], [False]])
    wrapper(td)
    assert wrapper.context()["mask"].sum(-1).tolist() == [1, 2, K]
    # a new batch size starts over
    wrapper(_step_td((2,), 3))
    assert wrapper.context()["mask"].sum(-1).tolist() == [1, 1]


def test_wrapper_errors():
    wrapper = DeFogInferenceWrapper(_policy(), inference_context=K)
    td = _step_td((2,), 0)
    del td["drop_span"]
    with pytest.raises(KeyError, match="drop_span"):
        wrapper(td)
    with pytest.raises(KeyError, match="StepCounter"):
        DeFogInferenceWrapper(make_defog_policy(DeFogActor(OBS, ACT, tiny_config())), inference_context=K)(
            _step_td((2,), 0).exclude("step_count"))
    with pytest.raises(ValueError, match="unknown arguments"):
        DeFogInferenceWrapper(_policy(), inference_context=K, env_keys={"foo": "bar"})
    with pytest.raises(TypeError, match="DeFogActor"):
        DeFogInferenceWrapper(torch.nn.Linear(2, 2), inference_context=K)


def test_fast_path_and_active_rows_match_the_full_policy():
    """The eval fast path (last block for the current slot only, the policy's own distribution
    module) gives the full policy's actions; ``active`` computes some sub-envs only."""
    import torch
    from tensordict import TensorDict

    from torchrl_defog.modules import DeFogInferenceWrapper, OnlineDeFogActor, make_defog_policy

    cfg = OnlineDeFogActor.default_config()
    cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 32, 2, 2, 64
    torch.manual_seed(0)
    policy = make_defog_policy(OnlineDeFogActor(4, 2, cfg)).eval()
    fast = DeFogInferenceWrapper(policy, inference_context=5)
    slow = DeFogInferenceWrapper(policy, inference_context=5)
    slow._fast = None
    assert fast._fast is not None
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for t in range(9):
            td = TensorDict({"observation": torch.randn(6, 4, generator=g), "return_to_go": torch.full((6, 1), 50.0),
                             "drop_span": torch.randint(0, 3, (6, 1), generator=g),
                             "step_count": torch.full((6, 1), t if t < 7 else t - 7)}, [6])
            if t == 4:
                fast.active = torch.tensor([True, False, True, True, False, True])
            a_fast = fast(td.clone())["action"]
            a_slow = slow(td.clone())["action"]
            live = fast.active if fast.active is not None else torch.ones(6, dtype=torch.bool)
            torch.testing.assert_close(a_fast[live], a_slow[live], atol=1e-5, rtol=1e-5)
            assert (a_fast[~live] == 0).all()
    fast.active = None
