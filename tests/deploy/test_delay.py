"""Ages instead of coins: arrival_spans, FrameDelayTransform, the sampler's max_delay, the controller."""
import pytest
import torch

from torchrl_defog.deploy import DeFogController, arrival_spans
from torchrl_defog.drop import drop_spans
from tests.envs._counting_env import CountingEnv, zero_policy


def test_arrival_spans_hand_computed():
    # frames 0..7: frame 1 two late (arrives 3), frame 4 three late (7), frame 5 one late (6), frame 6 lost
    delay = torch.tensor([0, 2, 0, 0, 3, 1, 0, 0])
    dropped = torch.tensor([0, 0, 0, 0, 0, 0, 1, 0]).bool()
    assert arrival_spans(delay, dropped=dropped).tolist() == [0, 1, 0, 0, 1, 2, 1, 0]
    # a trajectory start is on time whatever its delay, and spans never cross it
    start = torch.tensor([1, 0, 0, 1, 0]).bool()
    assert arrival_spans(torch.tensor([5, 4, 4, 4, 0]), start).tolist() == [0, 1, 2, 0, 0]
    with pytest.raises(ValueError, match=r"delay must be >= 0, got min -1"):
        arrival_spans(torch.tensor([0, -1]))


def test_arrival_spans_without_delays_are_drop_spans():
    g = torch.Generator().manual_seed(0)
    dropped = torch.rand(200, generator=g) < 0.6
    start = torch.rand(200, generator=g) < 0.05
    start[0] = True
    dropped &= ~start
    assert torch.equal(arrival_spans(torch.zeros(200, dtype=torch.long), start, dropped), drop_spans(dropped, start))


def _delay_env(delays=None, **kw):
    from torchrl.envs import Compose, StepCounter, TargetReturn, TransformedEnv

    from torchrl_defog.envs import FrameDelayTransform

    return TransformedEnv(CountingEnv(100), Compose(
        StepCounter(), TargetReturn(1000.0, out_keys=["return_to_go"], mode="reduce"),
        FrameDelayTransform(3, in_keys=["observation", "return_to_go"], delays=delays, **kw)))


def test_frame_delay_transform_hand_computed():
    delays = [0, 2, 0, 0, 3, 1, 0, 0]          # as above (no loss): frame j arrives at j + d_j
    td = _delay_env(delays).rollout(7, zero_policy)
    span = td["next", "drop_span"].squeeze(-1)
    assert span.tolist() == [1, 0, 0, 1, 2, 0, 0]
    t = torch.arange(1, 8)
    seen = t - span
    assert td["next", "observation"].squeeze(-1).tolist() == seen.float().tolist()
    # return-to-go of the frame seen: target minus rewards 1..j (reward of step k is k)
    assert td["next", "return_to_go"].squeeze(-1).tolist() == (1000.0 - seen * (seen + 1) / 2).tolist()
    # the true return-to-go keeps flowing into TargetReturn (not the delayed one)
    assert td["next", "frame_dropped"].squeeze(-1).tolist() == (span > 0).tolist()


def test_frame_delay_transform_random_with_drops():
    td = _delay_env(None, drop_rate=0.3, seed=1).rollout(60, zero_policy)
    span = td["next", "drop_span"].squeeze(-1)
    seen = torch.arange(1, 61) - span
    assert bool((span > 0).any()) and bool((span == 0).any())
    assert bool((seen[1:] >= seen[:-1]).all())     # never an older frame than already held
    assert td["next", "observation"].squeeze(-1).tolist() == seen.float().tolist()
    assert torch.allclose(td["next", "return_to_go"].squeeze(-1), 1000.0 - seen * (seen + 1) / 2)


def test_sampler_max_delay_reads_state_span_back():
    from tests.data.test_sampler import MASK, index_coded
    from torchrl_defog.data import make_defog_buffer

    data = index_coded([30, 25, 40])
    rb = make_defog_buffer(data, context_len=4, batch_size=16, drop_rate=0.2, seed=0, max_delay=3,
                           update_interval=None, fixed_mask=True)
    batch = rb.sample()
    sampler = rb.sampler
    expected = arrival_spans(sampler._delay, sampler.trajectories.traj_start, sampler.drop_mask)
    assert torch.equal(sampler.drop_span, expected)
    assert bool((sampler._delay > 0).any())
    mask = batch[MASK]
    span = batch["drop_span"].squeeze(-1)
    idx = batch["index"]
    assert torch.equal(span[mask], expected[idx[mask]])
    read = (idx - span).float()
    assert torch.equal(batch["observation"][..., 0][mask], read[mask])
    assert torch.equal(batch["return_to_go"][..., 0][mask], 10 * read[mask])
    assert torch.equal(batch["action"][..., 0][mask], -idx[mask].float())   # actions stay true
    # delays travel with the mask in the state dict (exact resume)
    state = sampler.state_dict()
    assert torch.equal(state["delay"], sampler._delay)


def test_controller_age_equals_inference_wrapper_in_delay_env(tiny_checkpoint):
    from torchrl.envs import Compose, DoubleToFloat, GymEnv, InitTracker, StepCounter, TargetReturn, TransformedEnv

    from torchrl_defog.envs import FrameDelayTransform
    from torchrl_defog.trainers.recipe import load_agent

    agent = load_agent(tiny_checkpoint)
    target = agent.cfg.target_return
    env = TransformedEnv(GymEnv("Hopper-v5"), Compose(
        DoubleToFloat(), StepCounter(), InitTracker(), TargetReturn(target, out_keys=["return_to_go"], mode="reduce"),
        FrameDelayTransform(3, in_keys=["observation", "return_to_go"], drop_rate=0.2, seed=2)))
    env.set_seed(0)
    agent.inference.reset()
    with torch.no_grad():
        td = env.rollout(30, agent.inference, break_when_any_done=False)
    done = td["next", "done"].squeeze(-1)
    T = int(done.nonzero()[0]) + 1 if bool(done.any()) else td.shape[0]
    span = td["drop_span"].squeeze(-1)
    assert bool((span[:T] > 0).any())
    ctrl = DeFogController.from_checkpoint(tiny_checkpoint)
    out = [ctrl.reset(td["observation"][0], target)]
    for t in range(1, T):   # the newest arrived frame with its age, as a link would deliver it
        out.append(ctrl.act(td["observation"][t], td["next", "reward"][t - 1, 0], age=int(span[t])))
    torch.testing.assert_close(torch.stack(out), td["action"][:T], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(ctrl.held_return_to_go, td["return_to_go"][T - 1].reshape(1))


def test_frame_delay_transform_batched_partial_resets():
    from torchrl.envs import TransformedEnv

    from torchrl_defog.envs import FrameDelayTransform

    # two sub-envs with episodes of 3 and 5 steps; frame t of every episode is 1 step late (t >= 1)
    env = TransformedEnv(CountingEnv([3, 5], batch_size=(2,)),
                         FrameDelayTransform(2, delays=[0] + [1] * 20))
    td = env.rollout(12, zero_policy, break_when_any_done=False)
    obs = td["next", "observation"].squeeze(-1)
    span = td["next", "drop_span"].squeeze(-1)
    # the true count restarts after each episode end; the agent sees the previous frame (span 1),
    # except at step 1 of an episode (frame 0 held: span 1 as well) - always count - 1, never negative
    true = torch.stack([torch.tensor([1, 2, 3, 1, 2, 3, 1, 2, 3, 1, 2, 3]), torch.tensor([1, 2, 3, 4, 5, 1, 2, 3, 4, 5, 1, 2])])
    assert torch.equal(span, torch.ones_like(span))
    assert torch.equal(obs, (true - 1).float())
    # the reset frame of a new episode is delivered at once (span 0) in the root after the reset
    starts = td["observation"].squeeze(-1)[:, 1:][(true[:, :-1] == torch.tensor([[3], [5]]))]
    assert bool((starts == 0).all())
    # random delays and losses, batched: what is seen is always a frame of the current episode
    env = TransformedEnv(CountingEnv([3, 5], batch_size=(2,)), FrameDelayTransform(2, drop_rate=0.3, seed=0))
    td = env.rollout(12, zero_policy, break_when_any_done=False)
    obs = td["next", "observation"].squeeze(-1)
    span = td["next", "drop_span"].squeeze(-1)
    assert bool((span > 0).any()) and bool((span <= true).all())
    assert torch.equal(obs, (true - span).float())
