"""TorchRL's stacked ``*_cat`` layout (its dt script): TorchRL's ``DecisionTransformerInferenceWrapper``
and ``DeFogInferenceWrapper`` give the same actions with a DeFog policy, drop spans included."""
import pytest
import torch
from torchrl.data import Composite
from torchrl.envs import CatFrames, Compose, StepCounter, TargetReturn, TensorDictPrimer, TransformedEnv, UnsqueezeTransform
from torchrl.modules import DecisionTransformerInferenceWrapper

from torchrl_defog.modules import DeFogActor, DeFogInferenceWrapper, OnlineDeFogActor, make_defog_policy

from ._tiny import tiny_config
from ._toy_env import ACT, OBS, ToyEnv

STACK, EPISODE = 20, 12  # a 12-step episode in a 20-step stacked context
PLAIN = ("observation", "action", "return_to_go", "drop_span")
CAT = tuple(f"{key}_cat" for key in PLAIN)
CAT_KEYS = dict(zip(("observation_key", "action_key", "return_to_go_key", "drop_span_key"), CAT))


def _dt_env(lengths=(EPISODE,), seed=3):
    """TorchRL's dt script env (TargetReturn, the action primer, Unsqueeze + CatFrames into
    ``*_cat``) with frame drops, the drop span stacked too; no StepCounter / InitTracker."""
    FrameDropTransform = pytest.importorskip("torchrl_defog.envs").FrameDropTransform
    base = ToyEnv(list(lengths))
    return TransformedEnv(base, Compose(
        TargetReturn(5.0, out_keys=["return_to_go"], mode="reduce"),
        FrameDropTransform(0.6, in_keys=["observation", "return_to_go"], seed=seed),
        TensorDictPrimer(Composite(action=base.action_spec.clone(), shape=base.batch_size)),
        UnsqueezeTransform(-2, in_keys=list(PLAIN), out_keys=list(CAT)),
        CatFrames(N=STACK, dim=-2, in_keys=list(CAT), padding="constant"),
    ))


def _net(cls=DeFogActor):
    torch.manual_seed(0)
    return cls(OBS, ACT, tiny_config(), max_drop_span=10, normalize=False).eval()


def _torchrl_wrapper(policy, inference_context):
    wrapper = DecisionTransformerInferenceWrapper(policy, inference_context=inference_context)
    wrapper.set_tensor_keys(observation="observation_cat", action="action_cat", return_to_go="return_to_go_cat")
    return wrapper


def _rollout(wrapper, env=None):
    with torch.no_grad():
        return (env or _dt_env()).rollout(EPISODE, wrapper, break_when_any_done=False)


@pytest.mark.parametrize("inference_context", [5, 12])
def test_torchrl_wrapper_and_defog_wrapper_give_the_same_actions(inference_context):
    net = _net()
    policy = make_defog_policy(net, **CAT_KEYS)
    ref = _rollout(_torchrl_wrapper(policy, inference_context))
    # the masked old context carries real drop spans, which TorchRL's wrapper passes through
    spans = ref["drop_span_cat"][0, -1].squeeze(-1)
    assert spans[:STACK - EPISODE].eq(0).all()  # CatFrames' padding
    if inference_context < EPISODE:
        assert spans[STACK - EPISODE:STACK - inference_context].gt(0).any(), spans

    exact = DeFogInferenceWrapper(policy, inference_context=inference_context)
    exact._fast = None  # the full policy, as TorchRL's wrapper runs it: bit-identical
    records = []
    exact.register_forward_hook(lambda mod, args, out: records.append(mod.context().clone()))
    out = _rollout(exact)
    assert torch.equal(out["action"], ref["action"])
    for t, ctx in enumerate(records):  # the masked slots: observation, action, rtg and span zero
        old = slice(0, max(STACK - inference_context, STACK - 1 - t))
        for key in PLAIN:
            assert not ctx[key][0, old].any(), (t, key)
        assert ctx["drop_span"][0, STACK - inference_context:].tolist() == ref["drop_span_cat"][0, t, STACK - inference_context:].tolist()
    # the eval fast path (last block for the current token only): same up to rounding
    fast = _rollout(DeFogInferenceWrapper(policy, inference_context=inference_context))
    torch.testing.assert_close(fast["action"], ref["action"], atol=1e-5, rtol=1e-5)
    if inference_context < EPISODE:
        # the actor's blank-slot rule is what makes TorchRL's wrapper agree
        net.mask_blank_spans = False
        unmasked = _rollout(_torchrl_wrapper(policy, inference_context))
        assert not torch.allclose(unmasked["action"], ref["action"])


def test_stacked_layout_with_plain_policy_keys_set_tensor_keys_and_online_actor():
    """A policy reading the plain names; the wrapper told the env's ``*_cat`` names, as
    TorchRL's wrapper is; a Gaussian actor in its deterministic mode."""
    net = _net(OnlineDeFogActor)
    ref = _rollout(_torchrl_wrapper(make_defog_policy(net, **CAT_KEYS), 5))
    wrapper = DeFogInferenceWrapper(make_defog_policy(net), inference_context=5)
    wrapper.set_tensor_keys(**dict(zip(PLAIN, CAT)))
    assert wrapper.in_keys == ["observation_cat", "return_to_go_cat", "drop_span_cat", "step_count"]
    wrapper._fast = None
    assert torch.equal(_rollout(wrapper)["action"], ref["action"])


def test_batched_stacked_env_with_partial_resets():
    """Sub-envs of different lengths reset at different steps; CatFrames restarts their stacks."""
    policy = make_defog_policy(_net(), **CAT_KEYS)
    lengths = (12, 7, 4)
    with torch.no_grad():
        ref = _dt_env(lengths).rollout(20, _torchrl_wrapper(policy, 5), break_when_any_done=False)
        ours = _dt_env(lengths).rollout(20, DeFogInferenceWrapper(policy, inference_context=5), break_when_any_done=False)
    torch.testing.assert_close(ours["action"], ref["action"], atol=1e-5, rtol=1e-5)


def test_per_step_env_with_cat_policy_reads_plain_keys():
    """The same ``*_cat`` policy in this package's per-step layout (rolling context)."""
    env = TransformedEnv(ToyEnv([9, 6]), Compose(
        StepCounter(), TargetReturn(5.0, out_keys=["return_to_go"], mode="reduce"),
        pytest.importorskip("torchrl_defog.envs").FrameDropTransform(0.5, in_keys=["observation", "return_to_go"], seed=1),
    ))
    wrapper = DeFogInferenceWrapper(make_defog_policy(_net(), **CAT_KEYS), inference_context=4)
    with pytest.raises(KeyError, match=r"set_tensor_keys\(return_to_go=\.\.\.\)"):
        with torch.no_grad():
            env.rollout(3, wrapper)
    wrapper.set_tensor_keys(observation="observation", return_to_go="return_to_go", drop_span="drop_span")
    with torch.no_grad():
        data = env.rollout(12, wrapper, break_when_any_done=False)
    assert data["action"].shape == (2, 12, ACT)
    assert wrapper.context()["mask"].sum(-1).tolist() == [3, 4]  # sub-env 0 restarted at step 9


def test_episode_starts_errors_and_bad_stacks():
    wrapper = DeFogInferenceWrapper(make_defog_policy(_net()), inference_context=4)
    td = _dt_env().reset()
    per_step = td.select("observation", "return_to_go", "drop_span")
    with pytest.raises(KeyError) as err:  # no StepCounter / InitTracker: one line naming the fix
        wrapper(per_step)
    message = err.value.args[0]
    assert "\n" not in message and "InitTracker()" in message and "StepCounter()" in message
    # the stacked layout needs every input stacked alike
    wrapper.set_tensor_keys(observation="observation_cat", action="action_cat", return_to_go="return_to_go_cat")
    with pytest.raises(ValueError, match="drop_span_cat"):
        wrapper(td.clone())
    wrapper.set_tensor_keys(drop_span="drop_span_cat")
    assert wrapper(td.clone())["action"].shape == (1, ACT)
    bad = td.clone()
    bad["action_cat"] = bad["action_cat"][:, 1:]
    with pytest.raises(ValueError, match="stacked alike"):
        wrapper(bad)
    # per-step rtg but a stacked observation: the old shape error, now named
    mixed = td.clone()
    mixed["return_to_go_cat"] = mixed["return_to_go"]
    mixed["step_count"] = torch.zeros(1, 1, dtype=torch.long)
    with pytest.raises(ValueError, match="stack every input"):
        wrapper(mixed)
    with pytest.raises(TypeError, match="unknown name"):
        wrapper.set_tensor_keys(reward="r")
    with pytest.raises(ValueError, match="out_keys"):
        wrapper.set_tensor_keys(out_action="not_an_output")
    with pytest.raises(ValueError, match="reads no 'drop_span'"):
        DeFogInferenceWrapper(make_defog_policy(_net(), drop_span_key=None), inference_context=4).set_tensor_keys(
            drop_span="drop_span_cat")


def test_inference_context_and_deprecated_context_len():
    policy = make_defog_policy(_net())
    with pytest.warns(DeprecationWarning, match="inference_context"):
        old = DeFogInferenceWrapper(policy, context_len=6)
    assert old.inference_context == old.context_len == 6
    assert DeFogInferenceWrapper(policy, inference_context=6).context_len == 6
    with pytest.raises(ValueError, match="disagree"), pytest.warns(DeprecationWarning):
        DeFogInferenceWrapper(policy, inference_context=5, context_len=6)
    with pytest.raises(TypeError, match="inference_context"):
        DeFogInferenceWrapper(policy)
    with pytest.raises(ValueError, match=">= 1"):
        DeFogInferenceWrapper(policy, inference_context=0)
