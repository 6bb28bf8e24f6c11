"""Train-time predicted fills: make_defog_buffer(placeholder="predicted", predictor=...)."""
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from torchrl_defog.data import FrameDropStorage, make_defog_buffer, make_transition_buffer
from torchrl_defog.drop import drop_spans
from torchrl_defog.modules import DynamicsModel


def make_data(n=120, length=30, obs_dim=3, act_dim=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, obs_dim, generator=g)
    return TensorDict({
        "observation": obs,
        "action": torch.rand(n, act_dim, generator=g) * 2 - 1,
        "episode": torch.arange(n) // length,
        ("next", "observation"): torch.randn(n, obs_dim, generator=g),
        ("next", "reward"): torch.randn(n, 1, generator=g),
        ("next", "done"): (torch.arange(n) % length == length - 1).unsqueeze(-1),
    }, [n])


def make_model(obs_dim=3, act_dim=2, seed=0):
    torch.manual_seed(seed)
    return DynamicsModel(obs_dim, act_dim, hidden=8, depth=2)


def reference_fill(model, data, index, span):
    """Per step: the model rolled from the frame ``span`` steps back through the true actions."""
    obs, act = data["observation"], data["action"]
    out = obs[index].clone()
    for j, (i, k) in enumerate(zip(index.tolist(), span.tolist())):
        if k > 0:
            out[j] = model.rollout(obs[i - k].unsqueeze(0), act[i - k:i].unsqueeze(0))[0, -1].detach()
    return out


def test_windows_are_exact_against_a_per_step_reference_and_follow_each_mask():
    data, model = make_data(), make_model()
    rb = make_defog_buffer(data, context_len=10, batch_size=16, drop_rate=0.7, update_interval=1, seed=0,
                           placeholder="predicted", predictor=model)
    fills = []
    for _ in range(3):  # the mask is re-drawn before every batch: the fill follows it
        batch = rb.sample()
        mask = batch["collector", "mask"]
        index, span = batch["index"][mask], batch["drop_span"][mask].squeeze(-1)
        assert (span > 0).any()
        expected = reference_fill(model, data, index, span)
        torch.testing.assert_close(batch["observation"][mask], expected, atol=1e-5, rtol=1e-5)
        # the return-to-go stays the last delivered frame's, the action the true one
        full = rb.storage._storage
        torch.testing.assert_close(batch["return_to_go"][mask], full["return_to_go"][index - span])
        torch.testing.assert_close(batch["action"][mask], full["action"][index])
        fills.append(rb.storage._fill[1].clone())
    assert not torch.equal(fills[0], fills[1])


@settings(max_examples=40, deadline=None)
@given(st.lists(st.booleans(), min_size=1, max_size=60), st.integers(2, 12))
def test_fill_of_any_mask_matches_the_reference(dropped, length):
    n = len(dropped)
    data, model = make_data(n=n, length=length), make_model()
    storage = FrameDropStorage(add_rtg(data), placeholder="predicted", predictor=model)
    traj_start = torch.arange(n) % length == 0
    span = drop_spans(torch.tensor(dropped) & ~traj_start, traj_start)
    fill = storage.predicted_frames(span)
    torch.testing.assert_close(fill, reference_fill(model, data, torch.arange(n), span), atol=1e-5, rtol=1e-5)


def add_rtg(data):
    return data.set("return_to_go", torch.zeros(data.shape[0], 1))


def test_transition_buffer_next_frames_are_predicted_too():
    data, model = make_data(), make_model()
    rb = make_transition_buffer(data, batch_size=64, drop_rate=0.6, seed=1, placeholder="predicted", predictor=model)
    batch = rb.sample()
    index = batch["index"]
    nxt_dropped = batch["next", "frame_dropped"].squeeze(-1)
    assert nxt_dropped.any()
    fill = rb.storage._fill[1]
    torch.testing.assert_close(batch["next", "observation"][nxt_dropped], fill[index[nxt_dropped] + 1])


def test_refusals():
    data, model = make_data(), make_model()
    with pytest.raises(ValueError, match="needs predictor=DynamicsModel"):
        make_defog_buffer(data, context_len=4, batch_size=2, drop_rate=0.5, placeholder="predicted")
    with pytest.raises(ValueError, match=r"DynamicsModel\(5, 2\) does not fit the data's 'observation' \(3,\)"):
        make_defog_buffer(data, context_len=4, batch_size=2, drop_rate=0.5, placeholder="predicted",
                          predictor=DynamicsModel(5, 2))
    with pytest.raises(TypeError, match="predictor must be a DynamicsModel"):
        make_defog_buffer(data, context_len=4, batch_size=2, drop_rate=0.5, placeholder="predicted",
                          predictor=torch.nn.Linear(3, 3))
    rb = make_defog_buffer(data, context_len=4, batch_size=2, drop_rate=0.5, placeholder="predicted",
                           predictor=model, max_delay=2, seed=0)
    with pytest.raises(ValueError, match="does not combine with train-time frame delays"):
        rb.sample()
