"""PredictedFrameTransform: lost frames filled with a dynamics model's one-step rollouts."""
import pytest
import torch
from torchrl.envs import Compose, ObservationNorm, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_defog import FrameDropTransform
from torchrl_defog.envs import PredictedFrameTransform
from torchrl_defog.envs.frame_drop import FrameDropPlacementError
from torchrl_defog.modules import DynamicsModel

from ._counting_env import CountingEnv


def counting_model(reward=False) -> DynamicsModel:
    """A model that knows the counting env exactly: next = obs + 1 (and reward = obs + 1)."""
    model = DynamicsModel(1, 1, hidden=4, depth=1, predict_reward=reward)
    with torch.no_grad():
        for p in model.parameters():
            p.zero_()
        model.delta_loc.fill_(1.0)
    return model


def random_model(seed=0) -> DynamicsModel:
    torch.manual_seed(seed)
    return DynamicsModel(1, 1, hidden=8, depth=2)


def ramp_policy(td):
    """Deterministic actions that differ per step and sub-env."""
    obs = td.get("observation")
    return td.set("action", torch.sin(obs * 0.7 + torch.arange(obs.shape[0]).view(-1, 1).float()))


def make_env(model, rate=0.6, lengths=(5, 7, 9), **kw):
    base = CountingEnv(lengths=list(lengths), batch_size=(len(lengths),))
    return TransformedEnv(base, Compose(FrameDropTransform(rate, seed=3), PredictedFrameTransform(model, **kw)))


def test_exact_model_recovers_every_lost_frame_with_partial_resets():
    env = make_env(counting_model())
    data = env.rollout(40, ramp_policy, break_when_any_done=False)
    dropped = data["next", "frame_dropped"]
    assert dropped.any() and (data["next", "done"]).any()  # drops and partial resets both happen
    # the counting env's untouched twin entry holds the true count
    assert torch.equal(data["next", "observation"], -data["next", "nested", "neg"])
    # the drop span is the frame-drop transform's (kept)
    held = TransformedEnv(CountingEnv(lengths=[5, 7, 9], batch_size=(3,)), FrameDropTransform(0.6, seed=3))
    ref = held.rollout(40, ramp_policy, break_when_any_done=False)
    assert torch.equal(ref["next", "drop_span"], data["next", "drop_span"])
    assert (data["next", "drop_span"] > 0).any()


def reference_rollout(model, steps, rate=0.6, lengths=(5, 7, 9)):
    """A per-step, per-sub-env reference of what the transform must emit."""
    held = TransformedEnv(CountingEnv(lengths=list(lengths), batch_size=(len(lengths),)),
                          FrameDropTransform(rate, seed=3))
    td = held.reset()
    estimate = td["observation"].clone()
    out = []
    for _ in range(steps):
        td["observation"] = estimate.clone()
        td = ramp_policy(td)
        td, nxt = held.step_and_maybe_reset(td)
        obs_next = td["next", "observation"].clone()
        for i in range(len(lengths)):
            if td["next", "frame_dropped"][i, 0]:
                pred, _, _ = model.predict(estimate[i:i + 1], td["action"][i:i + 1])
                obs_next[i] = pred[0].detach()
        out.append(obs_next)
        done = td["next", "done"].squeeze(-1)
        estimate = torch.where(done.unsqueeze(-1), nxt["observation"], obs_next)
        td = nxt
    return torch.stack(out, 1)


def test_matches_a_per_step_reference():
    model = random_model()
    data = make_env(model).rollout(30, ramp_policy, break_when_any_done=False)
    ref = reference_rollout(model, 30)
    torch.testing.assert_close(data["next", "observation"], ref, atol=1e-5, rtol=1e-5)


def test_check_env_specs():
    check_env_specs(make_env(random_model()), seed=0)
    check_env_specs(make_env(counting_model(reward=True), return_to_go_key=None), seed=0)


def test_zero_span_writes_span_zero():
    data = make_env(counting_model(), zero_span=True).rollout(30, ramp_policy, break_when_any_done=False)
    assert data["next", "frame_dropped"].any()
    assert (data["next", "drop_span"] == 0).all()


def test_predicted_return_to_go_with_a_reward_head():
    from torchrl.envs import TargetReturn

    model = counting_model(reward=True)
    with torch.no_grad():  # reward = 2 whatever the input
        model.reward_loc.fill_(2.0)
    base = CountingEnv(lengths=[50], batch_size=(1,))
    env = TransformedEnv(base, Compose(
        TargetReturn(100.0, out_keys=["return_to_go"], mode="reduce"),
        FrameDropTransform(0.7, in_keys=["observation", "return_to_go"], seed=1),
        PredictedFrameTransform(model, return_to_go_key="return_to_go")))
    data = env.rollout(20, ramp_policy, break_when_any_done=False)
    span = data["next", "drop_span"].squeeze(-1)
    rtg = data["next", "return_to_go"].squeeze(-1)
    true_rtg = 100.0 - torch.arange(1, 21).float().cumsum(0)  # reward of step t is t
    last = torch.arange(20) - span  # index of the last delivered frame (-1: the reset frame)
    held = torch.where(last >= 0, true_rtg[last.clamp_min(0)], torch.tensor(100.0))
    assert (span > 0).any()
    torch.testing.assert_close(rtg, held - 2.0 * span.float())


@pytest.mark.parametrize("where", ["alone", "before_drop", "after_norm"])
def test_placement_refused(where):
    model = random_model()
    base = CountingEnv(lengths=[9], batch_size=(1,))
    drop, pred = FrameDropTransform(0.5, seed=0), PredictedFrameTransform(model)
    norm = ObservationNorm(loc=0.0, scale=2.0, in_keys=["observation"])
    chain = {"alone": [pred], "before_drop": [pred, drop], "after_norm": [drop, norm, pred]}[where]
    expected = {  # the drop transform's own rule (a role registered after_drop_process) or the fill's
        "before_drop": r"PredictedFrameTransform\(in_keys=\['observation'\]\) is placed before FrameDropTransform",
    }.get(where, "must come right after a FrameDropTransform")
    with pytest.raises(FrameDropPlacementError, match=expected):
        TransformedEnv(base, Compose(*chain))


def test_bad_arguments():
    with pytest.raises(TypeError, match="expects a DynamicsModel"):
        PredictedFrameTransform(torch.nn.Linear(2, 2))
    with pytest.raises(ValueError, match="has none: train it with predict_reward=True"):
        PredictedFrameTransform(random_model(), return_to_go_key="return_to_go")


def test_float64_env_frames_are_predicted_in_float32_and_returned_in_float64():
    base = CountingEnv(lengths=[9, 9], batch_size=(2,), dtype=torch.float64)
    env = TransformedEnv(base, Compose(FrameDropTransform(0.6, seed=3), PredictedFrameTransform(counting_model())))
    data = env.rollout(8, ramp_policy, break_when_any_done=False)
    assert data["next", "observation"].dtype == torch.float64 and data["next", "frame_dropped"].any()
    assert torch.equal(data["next", "observation"].float(), -data["next", "nested", "neg"])


def test_the_fill_has_the_after_drop_process_role():
    """Registered as 'after_drop_process': the placement rules that walk a chain (a drop process
    after it, an env_factory handed to a sweep) know it needs the drops made before it."""
    from torchrl_defog.envs._frame_drop_placement import placement_role

    assert placement_role(PredictedFrameTransform(counting_model())) == "after_drop_process"
    assert placement_role(FrameDropTransform(0.5)) == "drop_process"
