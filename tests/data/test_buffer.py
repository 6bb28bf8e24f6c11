"""make_defog_buffer: state save/restore, TorchRL losses, placeholders, ablation switches."""
import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.envs.transforms import Transform
from torchrl.objectives import DTLoss

from torchrl_defog import MarkovDrop
from torchrl_defog.data import make_defog_buffer

from .test_sampler import MASK, check_batch, index_coded


def _samples(rb, n):
    return [rb.sample() for _ in range(n)]


def _assert_same(batches_a, batches_b):
    for a, b in zip(batches_a, batches_b):
        assert (a == b).all(), "batches differ"


@pytest.mark.parametrize("placeholder", ["last", "noise"])
def test_state_dict_restore_gives_identical_batches(placeholder):
    data = index_coded([30, 17, 40])
    kw = dict(context_len=6, batch_size=8, drop_rate=0.6, update_interval=3, placeholder=placeholder)
    rb = make_defog_buffer(data, seed=0, **kw)
    _samples(rb, 4)  # mid-interval: the counter matters
    rb.sampler.set_process(MarkovDrop(0.3, 0.8))
    rb.sample()
    state = rb.state_dict()
    expected = _samples(rb, 7)  # crosses re-draw boundaries
    fresh = make_defog_buffer(data, seed=123, **kw)
    fresh.load_state_dict(state)
    assert fresh.sampler.process == MarkovDrop(0.3, 0.8)
    _assert_same(expected, _samples(fresh, 7))


def test_dumps_loads_restore_gives_identical_batches(tmp_path):
    data = index_coded([25, 25])
    kw = dict(context_len=4, batch_size=5, drop_rate=0.5, update_interval=2)
    rb = make_defog_buffer(data, seed=0, **kw)
    _samples(rb, 3)
    rb.dumps(tmp_path / "rb")
    expected = _samples(rb, 5)
    fresh = make_defog_buffer(data, seed=9, **kw)
    fresh.loads(tmp_path / "rb")
    _assert_same(expected, _samples(fresh, 5))


def test_one_seed_fixes_everything():
    data = index_coded([20, 20, 5])
    a = make_defog_buffer(data, context_len=5, batch_size=4, drop_rate=0.5, update_interval=2, seed=7)
    b = make_defog_buffer(data, context_len=5, batch_size=4, drop_rate=0.5, update_interval=2, seed=7)
    torch.manual_seed(0)  # the global RNG plays no part
    first = _samples(a, 5)
    torch.manual_seed(1)
    _assert_same(first, _samples(b, 5))


def test_loaded_mask_of_another_dataset_is_rejected():
    rb = make_defog_buffer(index_coded([10, 10]), context_len=2, batch_size=1, drop_rate=0.5, seed=0)
    rb.sample()
    other = make_defog_buffer(index_coded([10, 11]), context_len=2, batch_size=1, seed=0)
    other.sampler.load_state_dict(rb.sampler.state_dict())
    with pytest.raises(ValueError, match="another dataset"):
        other.sample()


def test_dtloss_consumes_a_padded_batch():
    data = index_coded([3, 2, 40], obs_dim=2)
    rb = make_defog_buffer(data, context_len=8, batch_size=64, drop_rate=0.5, seed=0)
    batch = rb.sample()
    mask = batch[MASK]
    assert not mask.all()  # short trajectories: padding present
    torch.manual_seed(0)
    actor = TensorDictModule(torch.nn.Linear(2, 1), in_keys=["observation"], out_keys=["action"])
    loss_fn = DTLoss(actor)
    assert loss_fn.loss_mask_key == "auto"
    loss = loss_fn(batch)["loss"]
    with torch.no_grad():
        err = (actor.module(batch["observation"]) - batch["action"]).pow(2).squeeze(-1)
    assert torch.allclose(loss, err[mask].mean())
    loss.backward()
    assert actor.module.weight.grad is not None
    loss_fn.loss_mask_key = None
    assert not torch.allclose(loss_fn(batch)["loss"], err[mask].mean())


def test_online_dtloss_masks_padding():
    from tensordict.nn import NormalParamExtractor, ProbabilisticTensorDictModule as Prob
    from tensordict.nn import ProbabilisticTensorDictSequential
    from torchrl.modules import TanhNormal
    from torchrl.objectives import OnlineDTLoss

    rb = make_defog_buffer(index_coded([3, 2, 40]), context_len=8, batch_size=32, drop_rate=0.5, seed=0)
    batch = rb.sample()
    batch["action"] = batch["action"].tanh() * 0.5  # inside TanhNormal's support
    torch.manual_seed(0)
    net = TensorDictModule(torch.nn.Sequential(torch.nn.Linear(2, 2), NormalParamExtractor()),
                           in_keys=["observation"], out_keys=["loc", "scale"])
    actor = ProbabilisticTensorDictSequential(
        net, Prob(in_keys=["loc", "scale"], out_keys=["action"], distribution_class=TanhNormal)
    )
    loss_fn = OnlineDTLoss(actor, target_entropy=-1.0)
    out = loss_fn(batch)
    dist = actor.get_dist(batch)
    nll = -dist.log_prob(batch["action"])
    assert nll.shape == batch[MASK].shape
    assert torch.allclose(out["loss_log_likelihood"], nll[batch[MASK]].mean(), atol=1e-5)


def test_torchrl_dt_actor_runs_on_a_batch():
    from torchrl.modules import DTActor

    rb = make_defog_buffer(index_coded([12, 30], obs_dim=3), context_len=5, batch_size=4, drop_rate=0.5, seed=0)
    batch = rb.sample()
    cfg = dict(n_embd=16, n_layer=1, n_head=1, n_inner=32, activation="relu", n_positions=32,
               resid_pdrop=0.0, attn_pdrop=0.0)
    model = DTActor(state_dim=3, action_dim=1, transformer_config=cfg)
    actor = TensorDictModule(model, in_keys=["observation", "action", "return_to_go"], out_keys=["action"])
    out = DTLoss(actor)(batch)
    assert out["loss"].isfinite()


def test_transforms_see_dropped_frames_and_mask():
    seen = {}

    class Spy(Transform):
        def forward(self, td):
            seen["keys"] = set(td.keys(True, True))
            seen["obs"] = td["observation"].clone()
            seen["span"] = td["drop_span"].clone()
            return td

    rb = make_defog_buffer(index_coded([20, 20]), context_len=4, batch_size=16, drop_rate=0.8, seed=0,
                           transform=Spy())
    batch = rb.sample()
    assert {MASK, "drop_span", "frame_dropped"} <= seen["keys"]
    assert torch.equal(seen["obs"], batch["observation"])
    assert torch.equal(seen["span"], batch["drop_span"])


def test_prefetch_threads_keep_windows_and_reads_aligned():
    rb = make_defog_buffer(index_coded([9, 33, 4, 20]), context_len=6, batch_size=8, drop_rate=0.7,
                           update_interval=2, seed=0, prefetch=3)
    for _ in range(10):
        check_batch(rb.sample(), rb.sampler, 6, current_mask=False)


def test_zeros_placeholder():
    rb = make_defog_buffer(index_coded([40, 40]), context_len=6, batch_size=32, drop_rate=0.6, seed=0,
                           placeholder="zeros")
    batch = rb.sample()
    valid = batch[MASK]
    dropped = batch["frame_dropped"].squeeze(-1) & valid
    kept = ~batch["frame_dropped"].squeeze(-1) & valid
    assert dropped.any() and kept.any()
    assert (batch["observation"][dropped] == 0).all() and (batch["return_to_go"][dropped] == 0).all()
    assert (batch["observation"][kept][:, 0] == batch["index"][kept].float()).all()
    assert (batch["action"][valid].squeeze(-1) == -batch["index"][valid].float()).all()


def test_noise_placeholder_statistics():
    # a random walk: step-to-step change ~ N(0.5, 2^2) per feature
    n, lengths = 40000, [400] * 100
    g = torch.Generator().manual_seed(0)
    steps = 0.5 + 2.0 * torch.randn(n, 2, generator=g)
    data = index_coded(lengths, obs_dim=2)
    data["observation"] = torch.randn(n, 2, generator=g)
    data["next", "observation"] = data["observation"] + steps
    scale = 0.5
    rb = make_defog_buffer(data, context_len=1, batch_size=20000, drop_rate=0.8, seed=0,
                           placeholder="noise", noise_scale=scale, update_interval=None)
    batch = rb.sample()
    idx = batch["index"][:, 0]
    k = batch["drop_span"][:, 0].float()
    held = data["observation"][idx - batch["drop_span"][:, 0, 0]]
    noise = batch["observation"][:, 0] - held
    kept = k[:, 0] == 0
    assert (noise[kept] == 0).all()
    z = (noise[~kept] / scale - k[~kept] * 0.5) / (2.0 * k[~kept].sqrt())
    assert abs(z.mean().item()) < 0.03 and abs(z.std().item() - 1) < 0.03
    # fixed while the mask is: the same transition gets the same noise in the next batch
    again = rb.storage[idx]["observation"]
    assert torch.equal(again, batch["observation"][:, 0])
    # the return-to-go is held, not noised
    assert (batch["return_to_go"][:, 0, 0] == 10 * (idx - batch["drop_span"][:, 0, 0]).float()).all()


def test_drop_action():
    rb = make_defog_buffer(index_coded([30, 30]), context_len=5, batch_size=32, drop_rate=0.7, seed=0,
                           drop_action=True)
    batch = rb.sample()
    v = batch[MASK]
    read = (batch["index"] - batch["drop_span"].squeeze(-1))[v]
    assert (batch["action"][v].squeeze(-1) == -read.float()).all()
    assert (batch["action_target"][v].squeeze(-1) == -batch["index"][v].float()).all()
    assert (batch["drop_span"][v] > 0).any()
    loss = DTLoss(TensorDictModule(torch.nn.Linear(2, 1), in_keys=["observation"], out_keys=["action"]))
    loss.set_keys(action_target="action_target")
    assert loss(batch)["loss"].isfinite()


def test_drop_next_gives_the_next_frame_as_seen():
    lengths = [15, 1, 30]
    rb = make_defog_buffer(index_coded(lengths), context_len=1, batch_size=400, drop_rate=0.6, seed=0,
                           drop_next=True)
    batch = rb.sample().squeeze(1)
    s = rb.sampler
    i = batch["index"]
    n = s.drop_mask.numel()
    last = s.trajectories.end_of[i] == i
    nxt = (i + 1).clamp_max(n - 1)
    seen_next = torch.where(last, i + 1, nxt - s.drop_span[nxt])  # index-coded: value = index
    assert (batch["next", "observation"][:, 0] == seen_next.float()).all()
    exp_span = torch.where(last, torch.zeros_like(i), s.drop_span[nxt])
    assert (batch["next", "drop_span"].squeeze(-1) == exp_span).all()
    assert (batch["next", "frame_dropped"].squeeze(-1) == (exp_span > 0)).all()
    assert (batch["observation"][:, 0] == (i - batch["drop_span"].squeeze(-1)).float()).all()
    assert batch["next", "frame_dropped"].any() and last.any()


def test_loaded_minari_dataset_feeds_the_buffer(tmp_path):
    from torchrl_defog.data import add_trajectory_keys, load_dataset
    from torchrl_defog.datasets import generate_dataset

    data = load_dataset(generate_dataset("hopper", "random", steps=120, out=str(tmp_path)))
    # the loader's timestep / return-to-go agree with the buffer's own computation
    recomputed = add_trajectory_keys(data.exclude("timestep", "return_to_go"))
    assert torch.equal(recomputed["timestep"], data["timestep"])
    assert torch.allclose(recomputed["return_to_go"], data["return_to_go"], atol=1e-4)
    rb = make_defog_buffer(data, context_len=10, batch_size=32, drop_rate=0.8, seed=0)
    batch = rb.sample()
    v = batch[MASK]
    read = (batch["index"] - batch["drop_span"].squeeze(-1))[v]
    assert torch.equal(batch["observation"][v], data["observation"][read])
    assert torch.equal(batch["return_to_go"][v], data["return_to_go"][read])
    assert torch.equal(batch["action"][v], data["action"][batch["index"][v]])
