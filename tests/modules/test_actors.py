import pytest
import torch
from torchrl.modules import DTActor, OnlineDTActor
from torchrl.objectives import DTLoss, OnlineDTLoss

from torchrl_defog.modules import DeFogActor, OnlineDeFogActor, load_vanilla_dt_state_dict, make_defog_policy

from ._tiny import ACT, K, OBS, batch_td, inputs, tiny_config

ARGS3 = ("observation", "action", "return_to_go")


@pytest.mark.parametrize("vanilla_cls, defog_cls", [(DTActor, DeFogActor), (OnlineDTActor, OnlineDeFogActor)])
def test_torchrl_actor_checkpoint_loads(vanilla_cls, defog_cls):
    vanilla = vanilla_cls(OBS, ACT, transformer_config=tiny_config()).eval()
    defog = defog_cls(OBS, ACT, tiny_config(), rtg_scale=1.0).eval()
    load_vanilla_dt_state_dict(defog, vanilla.state_dict())
    x = inputs(2, 3)
    ref = vanilla(*(x[k] for k in ARGS3))
    for out in (defog(*(x[k] for k in ARGS3)), defog(*(x[k] for k in ARGS3), drop_span=x["drop_span"])):
        for a, b in zip(out if isinstance(out, tuple) else (out,), ref if isinstance(ref, tuple) else (ref,)):
            torch.testing.assert_close(a, b)


@pytest.mark.parametrize("batch", [(), (4,), (2, 3)])
def test_actor_shapes_and_aux_heads(batch):
    x = inputs(*batch)
    x.pop("timestep")
    out = DeFogActor(OBS, ACT, tiny_config())(**x)
    assert out.shape == (*batch, K, ACT)
    act, s, g = DeFogActor(OBS, ACT, tiny_config(), aux_heads=True)(**x)
    assert (act.shape, s.shape, g.shape) == ((*batch, K, ACT), (*batch, K, OBS), (*batch, K, 1))
    loc, scale, s, g = OnlineDeFogActor(OBS, ACT, tiny_config(), aux_heads=True)(**x)
    assert loc.shape == scale.shape == (*batch, K, ACT) and s.shape == (*batch, K, OBS)
    assert bool((scale >= torch.tensor(-5.0).exp() - 1e-6).all() and (scale <= torch.tensor(2.0).exp() + 1e-5).all())


def _garbage_padding(td):
    """The same batch with garbage at padded steps (inputs and targets)."""
    mask = td["collector", "mask"]
    out = td.clone()
    for key in ("observation", "action", "return_to_go"):
        out[key] = torch.where(mask.unsqueeze(-1), td[key], torch.full_like(td[key], 0.77))
    out["drop_span"] = torch.where(mask.unsqueeze(-1), td["drop_span"], torch.full_like(td["drop_span"], 9))
    return out


def test_dtloss_consumes_defog_actor_with_mask():
    torch.manual_seed(0)
    policy = make_defog_policy(DeFogActor(OBS, ACT, tiny_config()).eval())  # no GPT-2 embd dropout
    loss = DTLoss(policy)
    td = batch_td(4, valid=torch.tensor([K, 3, 1, 5]))
    value = loss(td)["loss"]
    # equals the MSE over valid steps only
    pred = policy(td.clone())["action"]
    mask = td["collector", "mask"]
    manual = ((pred - td["action"]) ** 2)[mask].mean()
    torch.testing.assert_close(value, manual)
    torch.testing.assert_close(loss(_garbage_padding(td))["loss"], value)
    # TorchRL's "auto" mask key is what the sampler writes
    loss.loss_mask_key = None
    assert not torch.allclose(loss(_garbage_padding(td))["loss"], value)


def test_online_dtloss_consumes_online_defog_actor_with_mask():
    policy = make_defog_policy(OnlineDeFogActor(OBS, ACT, tiny_config()).eval(), None)
    loss = OnlineDTLoss(policy, target_entropy=-float(ACT))
    td = batch_td(4, valid=torch.tensor([K, 3, 1, 5]))
    td["action"] = td["action"].clamp(-0.9, 0.9)
    out = loss(td)
    assert torch.isfinite(out["loss_log_likelihood"])
    garbage = _garbage_padding(td)
    garbage["action"] = garbage["action"].clamp(-0.9, 0.9)
    again = loss(garbage)
    torch.testing.assert_close(again["loss_log_likelihood"], out["loss_log_likelihood"])
    (out["loss_log_likelihood"] + out["loss_entropy"]).backward()
    assert policy.module[0].module.transformer.embed_drop_span.weight.grad is not None


def test_policy_keys_configurable():
    net = DeFogActor(OBS, ACT, tiny_config(), max_timestep=100).eval()
    policy = make_defog_policy(
        net, drop_span_key=("defog", "span"), timestep_key="t", mask_key=("collector", "mask"),
        observation_key="observation_cat",
    )
    assert set(policy.in_keys) == {"observation_cat", "action", "return_to_go", ("defog", "span"), "t",
                                   ("collector", "mask")}
    td = batch_td(2)
    td["observation_cat"] = td["observation"]
    td["defog", "span"] = td["drop_span"]
    td["t"] = td["timestep"]
    ref = net(td["observation"], td["action"], td["return_to_go"], td["drop_span"], td["timestep"])
    torch.testing.assert_close(policy(td)["param"], ref)
    with pytest.raises(TypeError, match="DeFogActor or OnlineDeFogActor"):
        make_defog_policy(torch.nn.Linear(2, 2))


def test_tiny_model_overfits_tiny_dataset():
    torch.manual_seed(0)
    net = DeFogActor(OBS, ACT, tiny_config(), max_drop_span=8, rtg_scale=10.0)
    policy = make_defog_policy(net)
    loss_fn = DTLoss(policy)
    td = batch_td(8, valid=torch.tensor([K, K, 4, K, 2, K, 5, K]), seed=3)
    td["action"] = td["action"] * 0.9
    opt = torch.optim.Adam(policy.parameters(), lr=3e-3)
    first = None
    for _ in range(300):
        loss = loss_fn(td)["loss"]
        first = first if first is not None else loss.item()
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 0.25)
        opt.step()
    assert loss.item() < first / 10, (first, loss.item())


def test_policy_safe_and_distribution_kwargs():
    from torchrl.data import Bounded

    spec = Bounded(-2.0, 2.0, shape=(ACT,))
    det = make_defog_policy(DeFogActor(OBS, ACT, tiny_config()), spec)
    gauss = make_defog_policy(OnlineDeFogActor(OBS, ACT, tiny_config()))
    # defaults unchanged (checkpoints and golden runs): TorchRL's dt / odt script keywords
    assert set(det.module[1].distribution_kwargs) == {"low", "high"} and not det.module[1].safe
    assert {k: float(v) for k, v in gauss.module[1].distribution_kwargs.items()} == {
        "low": -1.0, "high": 1.0, "tanh_loc": 0.0, "upscale": 5.0}
    # updates over the defaults; safe_tanh is TanhDelta's safe
    det = make_defog_policy(DeFogActor(OBS, ACT, tiny_config()), spec, safe=True,
                            distribution_kwargs=dict(safe_tanh=False, atol=1e-4))
    assert det.module[1].safe and det.module[1].distribution_kwargs["safe"] is False
    assert det.module[1].distribution_kwargs["atol"] == 1e-4 and det.module[1].distribution_kwargs["high"].eq(2).all()
    gauss = make_defog_policy(OnlineDeFogActor(OBS, ACT, tiny_config()), distribution_kwargs=dict(safe_tanh=False, upscale=2.0))
    assert gauss.module[1].distribution_kwargs["safe_tanh"] is False and gauss.module[1].distribution_kwargs["upscale"] == 2.0
    td = batch_td(2)
    out = det(td.clone())
    torch.testing.assert_close(out["action"], 2 * torch.tanh(out["param"]))
    with pytest.raises(ValueError, match="twice"):
        make_defog_policy(DeFogActor(OBS, ACT, tiny_config()), distribution_kwargs=dict(safe=True, safe_tanh=False))


def test_blank_slots_read_as_span_zero_in_training_and_at_one_slot():
    """Blank slots (observation, action and rtg all zero) get span 0, in forward and forward_at;
    a slot with one field non-zero is a real step, its span kept."""
    net = DeFogActor(OBS, ACT, tiny_config(), max_drop_span=4, rtg_scale=1.0).eval()
    x = inputs(3)
    x.pop("timestep")
    x["drop_span"] = x["drop_span"].clamp(min=1)
    for key in ("observation", "action", "return_to_go"):
        x[key][:, :2] = 0.0
    zeroed = dict(x, drop_span=torch.where(torch.arange(K).view(1, K, 1) < 2, 0, x["drop_span"]))
    torch.testing.assert_close(net(**x), net(**zeroed), rtol=0, atol=0)
    pos = torch.full((3,), K - 1)
    torch.testing.assert_close(net.forward_at(**x, position=pos), net(**zeroed)[:, -1], rtol=1e-5, atol=1e-6)
    net.mask_blank_spans = False
    assert not torch.allclose(net(**x), net(**zeroed))
    # one field non-zero: a real step, its span is kept
    net.mask_blank_spans = True
    x["action"][:, 0] = 0.5
    assert not torch.allclose(net(**x)[:, 0], net(**dict(x, drop_span=zeroed["drop_span"]))[:, 0])
