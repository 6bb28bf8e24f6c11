import pytest
import torch
from hypothesis import given, settings, strategies as st
from torchrl.modules import DecisionTransformer

from torchrl_defog.modules import DropSpanDecisionTransformer, load_vanilla_dt_state_dict

from ._tiny import ACT, K, OBS, inputs, tiny_config

torch.manual_seed(0)


def model(**kw):
    m = DropSpanDecisionTransformer(OBS, ACT, tiny_config(), **kw)
    return m.eval()


def embed_ln_input(m, *args, **kwargs):
    """The interleaved token embeddings [B, 3K, h] the trunk receives."""
    seen = {}
    handle = m.embed_ln.register_forward_pre_hook(lambda mod, a: seen.setdefault("x", a[0]))
    try:
        m(*args, **kwargs)
    finally:
        handle.remove()
    return seen["x"]


@pytest.mark.parametrize("batch", [(), (5,), (2, 3)])
def test_shapes(batch):
    m = model(max_timestep=100)
    x = inputs(*batch)
    out = m(**x)
    assert out.shape == (*batch, K, 16)
    assert m.tokens(**x).shape == (*batch, K, 3, 16)
    # multi-batch equals the flattened batch
    if len(batch) == 2:
        flat = m(**{k: v.flatten(0, 1) for k, v in x.items()})
        torch.testing.assert_close(out.flatten(0, 1), flat)


def test_drop_span_only_on_state_and_rtg_tokens():
    m = model(max_drop_span=10)
    x = inputs(4)
    with torch.no_grad():
        base = embed_ln_input(m, x["observation"], x["action"], x["return_to_go"])
        span = embed_ln_input(m, x["observation"], x["action"], x["return_to_go"], x["drop_span"])
        # probe: zero every row but span 3's; only steps with span 3 move
        m.embed_drop_span.weight.zero_()
        m.embed_drop_span.weight[3] = 1.0
        probe = embed_ln_input(m, x["observation"], x["action"], x["return_to_go"], x["drop_span"])
    diff = (span - base).reshape(4, K, 3, 16)
    d = diff[:, :, 2]
    assert torch.equal(d, torch.zeros_like(d)), "action tokens must not get a drop-span embedding"
    torch.testing.assert_close(diff[:, :, 0], diff[:, :, 1])  # same vector on rtg and state
    probe_diff = (probe - base).reshape(4, K, 3, 16)
    is3 = (x["drop_span"].squeeze(-1) == 3).unsqueeze(-1).float()
    for tok in (0, 1):
        torch.testing.assert_close(probe_diff[:, :, tok], is3.expand(-1, -1, 16))
    assert torch.equal(probe_diff[:, :, 2], torch.zeros_like(probe_diff[:, :, 2]))


def test_timestep_on_all_tokens_and_implicit_variant():
    x = inputs(4)
    m = model(max_timestep=60)
    args = (x["observation"], x["action"], x["return_to_go"])
    with torch.no_grad():
        m.embed_drop_span.weight.zero_()
        m.embed_timestep.weight[0] = 0
        base = embed_ln_input(m, *args, x["drop_span"], torch.zeros_like(x["timestep"]))
        with_t = embed_ln_input(m, *args, x["drop_span"], x["timestep"])
    w = m.embed_timestep(x["timestep"].squeeze(-1))
    diff = (with_t - base).reshape(4, K, 3, 16)
    for tok in range(3):
        torch.testing.assert_close(diff[:, :, tok], w)

    imp = model(max_timestep=60, implicit=True)
    assert imp.embed_drop_span is None
    with torch.no_grad():
        imp.embed_timestep.weight[0] = 0
        base = embed_ln_input(imp, *args, x["drop_span"], torch.zeros_like(x["timestep"]))
        with_t = embed_ln_input(imp, *args, x["drop_span"], x["timestep"])
    diff = (with_t - base).reshape(4, K, 3, 16)
    t, k = x["timestep"].squeeze(-1), x["drop_span"].squeeze(-1)
    delivered = imp.embed_timestep((t - k).clamp(min=0))
    torch.testing.assert_close(diff[:, :, 0], delivered)
    torch.testing.assert_close(diff[:, :, 1], delivered)
    torch.testing.assert_close(diff[:, :, 2], imp.embed_timestep(t))


def test_span_clamped_at_max_drop_span():
    m = model(max_drop_span=5)
    x = inputs(3)
    big = x["drop_span"].clone()
    big[:, -1] = 5
    out5 = m(**{**x, "drop_span": big})
    big[:, -1] = 10_000
    out_big = m(**{**x, "drop_span": big})
    torch.testing.assert_close(out5, out_big)
    big[:, -1] = 4
    assert not torch.allclose(m(**{**x, "drop_span": big})[:, -1], out5[:, -1])


def _perturb(x, where):
    """Replaces every input at the steps where ``where`` [B, K] is True by garbage."""
    g = torch.Generator().manual_seed(123)
    out = {}
    for key, v in x.items():
        w = where.view(*where.shape, 1)
        noise = (
            torch.randint(0, 40, v.shape, generator=g)
            if not v.dtype.is_floating_point
            else torch.randn(v.shape, generator=g) * 100
        )
        out[key] = torch.where(w, noise, v)
    return out


@settings(max_examples=15, deadline=None)
@given(valid=st.lists(st.integers(1, K), min_size=3, max_size=3))
def test_right_padding_irrelevant(valid):
    """Right padding cannot reach valid steps, with or without the mask."""
    m = model(max_timestep=100)
    x = inputs(3)
    mask = torch.arange(K) < torch.tensor(valid).unsqueeze(-1)
    y = _perturb(x, ~mask)
    for kw in ({}, {"mask": mask}):
        a, b = m(**x, **kw), m(**y, **kw)
        torch.testing.assert_close(a[mask], b[mask])


@settings(max_examples=15, deadline=None)
@given(bits=st.lists(st.booleans(), min_size=K, max_size=K))
def test_masked_steps_irrelevant_anywhere(bits):
    """With the mask, masked steps anywhere (left, middle) do not change valid outputs."""
    m = model()
    mask = torch.tensor(bits).expand(2, K).clone()
    mask[:, -1] = True
    x = inputs(2)
    y = _perturb(x, ~mask)
    a, b = m(**x, mask=mask), m(**y, mask=mask)
    assert torch.isfinite(a[mask]).all()
    torch.testing.assert_close(a[mask], b[mask])
    if not mask.all():  # and without the mask they do matter: the mask does something
        assert not torch.allclose(m(**x)[:, -1], m(**y)[:, -1])


def test_vanilla_equivalence_and_checkpoint_loading():
    vanilla = DecisionTransformer(OBS, ACT, tiny_config()).eval()
    m = model(rtg_scale=1.0)
    missing = load_vanilla_dt_state_dict(m, vanilla.state_dict())
    assert set(missing) == {"embed_drop_span.weight", "obs_loc", "obs_scale", "rtg_scale"}
    x = inputs(2, 3)
    ref = vanilla(x["observation"], x["action"], x["return_to_go"])
    torch.testing.assert_close(m(x["observation"], x["action"], x["return_to_go"]), ref)
    # zero_new: the drop-span table is a no-op until trained
    torch.testing.assert_close(m(x["observation"], x["action"], x["return_to_go"], x["drop_span"]), ref)
    # without zeroing, spans change the output
    m2 = model(rtg_scale=1.0)
    load_vanilla_dt_state_dict(m2, vanilla.state_dict(), zero_new=False)
    assert not torch.allclose(m2(**{k: x[k] for k in ("observation", "action", "return_to_go", "drop_span")}), ref)
    # a checkpoint of another architecture is refused with the names
    bad = {k: v for k, v in vanilla.state_dict().items() if k != "embed_state.weight"}
    with pytest.raises(KeyError, match="embed_state.weight"):
        load_vanilla_dt_state_dict(model(), bad)
    with pytest.raises(KeyError, match="foo"):
        load_vanilla_dt_state_dict(model(), {**vanilla.state_dict(), "foo": torch.zeros(1)})


def test_normalisation_inside_module_and_in_state_dict():
    loc, scale = torch.randn(OBS), torch.rand(OBS) + 0.5
    m = model(obs_loc=loc, obs_scale=scale, rtg_scale=250.0)
    ref = model()
    ref.load_state_dict({**m.state_dict(), "obs_loc": torch.zeros(OBS), "obs_scale": torch.ones(OBS),
                         "rtg_scale": torch.tensor(1.0)})
    x = inputs(3)
    pre = {**x, "observation": (x["observation"] - loc) / scale, "return_to_go": x["return_to_go"] / 250.0}
    torch.testing.assert_close(m(**x), ref(**pre))
    sd = m.state_dict()
    assert torch.equal(sd["obs_loc"], loc) and float(sd["rtg_scale"]) == 250.0
    again = model()
    again.load_state_dict(sd)
    torch.testing.assert_close(again(**x), m(**x))
    m.set_normalization(obs_scale=torch.zeros(OBS))
    assert (m.obs_scale > 0).all()


@pytest.mark.parametrize(
    "change, error, match",
    [
        (dict(observation=torch.zeros(2, K, OBS + 1)), ValueError, "observation must have shape"),
        (dict(action=torch.zeros(2, K, ACT + 1)), ValueError, "action must have shape"),
        (dict(action=torch.zeros(2, K - 1, ACT)), ValueError, r"action must have shape \(2, 6, 2\)"),
        (dict(return_to_go=torch.zeros(2, K)), ValueError, "return_to_go must have shape"),
        (dict(drop_span=torch.zeros(2, K, 1)), TypeError, "drop_span must be an integer tensor"),
        (dict(drop_span=torch.zeros(2, K, dtype=torch.long)), ValueError, "drop_span must have shape"),
        (dict(drop_span=-torch.ones(2, K, 1, dtype=torch.long)), ValueError, "drop_span must be >= 0"),
        (dict(timestep=-torch.ones(2, K, 1, dtype=torch.long)), ValueError, "timestep must be >= 0"),
        (dict(timestep=None), ValueError, "pass timestep"),
        (dict(mask=torch.ones(2, K, 1, dtype=torch.bool)), ValueError, "mask must have shape"),
        (dict(observation=torch.zeros(K, OBS)), ValueError, "action must have shape"),
    ],
)
def test_bad_input(change, error, match):
    m = model(max_timestep=100)
    x = {**inputs(2), **change}
    with pytest.raises(error, match=match):
        m(**x)


def test_bad_config_and_long_context():
    m = DropSpanDecisionTransformer(OBS, ACT, tiny_config(n_positions=12))
    with pytest.raises(ValueError, match="K=5 needs 3\\*K=15 positions.*n_positions=12"):
        m(**{k: v for k, v in inputs(1, k=5).items() if k != "timestep"})
    with pytest.raises(ValueError, match="needs max_timestep"):
        DropSpanDecisionTransformer(OBS, ACT, tiny_config(), implicit=True)
    with pytest.raises(ValueError, match="obs_loc must have shape"):
        DropSpanDecisionTransformer(OBS, ACT, tiny_config(), obs_loc=torch.zeros(OBS + 1))


@pytest.mark.parametrize("with_mask", [False, True])
def test_fast_trunk_equals_hf_forward(with_mask):
    """The module's own loop over GPT-2's blocks == GPT2Model.forward (eager and sdpa)."""
    x = inputs(3)
    x.pop("timestep")
    fast = model()
    mask = torch.ones(3, K, dtype=torch.bool)
    mask[0, :2] = False  # left padding
    mask[1, 3] = False  # a hole
    kw = {"mask": mask} if with_mask else {}
    ref = fast(**x, **kw)
    for impl in ("eager", "sdpa"):
        hf = model(attn_implementation=impl, fast_trunk=False)
        hf.load_state_dict(fast.state_dict())
        torch.testing.assert_close(hf(**x, **kw)[mask], ref[mask])
    # train mode: the same dropout modules drive both (GPT-2's embedding dropout, 0.1 whatever
    # TorchRL's config says, set to 0 here: then equal outputs)
    for m in (fast, hf):
        m.transformer.drop.p = 0.0
        m.train()
    torch.testing.assert_close(hf(**x, **kw)[mask], fast(**x, **kw)[mask])


def test_no_transformers_vocab_warning_on_construction():
    """transformers >= 5 warns about bos/eos ids under TorchRL's vocab_size=1; it is filtered."""
    import subprocess
    import sys

    code = ("from torchrl_defog.modules.transformer import DropSpanDecisionTransformer as D\n"
            "D(3, 2, config=dict(n_embd=16, n_layer=1, n_head=1, n_inner=32, n_positions=64,"
            " activation='relu', resid_pdrop=0.1, attn_pdrop=0.1))\n"
            "import transformers.utils.logging as L\n"
            "L.get_logger('transformers.configuration_utils').warning('other warning stays')\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "token_id must be" not in r.stderr
    assert "other warning stays" in r.stderr


def test_vanilla_loader_sets_the_vanilla_normalisation():
    # a module built with the project's defaults (rtg_scale 1000) and dataset normalisation
    # still reproduces TorchRL's vanilla DT after loading its weights
    vanilla = DecisionTransformer(OBS, ACT, tiny_config()).eval()
    m = model(obs_loc=torch.randn(OBS), obs_scale=torch.rand(OBS) + 0.5)
    assert float(m.rtg_scale) == 1000.0
    load_vanilla_dt_state_dict(m, vanilla.state_dict())
    assert float(m.rtg_scale) == 1.0 and torch.equal(m.obs_loc, torch.zeros(OBS))
    x = inputs(2, 3)
    args = (x["observation"], x["action"], x["return_to_go"])
    torch.testing.assert_close(m(*args), vanilla(*args))
    kept = model(rtg_scale=250.0)
    load_vanilla_dt_state_dict(kept, vanilla.state_dict(), vanilla_normalization=False)
    assert float(kept.rtg_scale) == 250.0
    assert not torch.allclose(kept(*args), vanilla(*args))


def test_vanilla_dt_actor_loads_into_defog_actor_with_defaults():
    from torchrl.modules import DTActor

    from torchrl_defog.modules import DeFogActor

    cfg = DTActor.default_config()
    cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 32, 1, 1, 64
    vanilla = DTActor(OBS, ACT, transformer_config=cfg).eval()
    defog = DeFogActor(OBS, ACT, cfg).eval()  # rtg_scale 1000 by default
    load_vanilla_dt_state_dict(defog, vanilla.state_dict())
    x = inputs(2, 3)
    args = (x["observation"], x["action"], x["return_to_go"])
    torch.testing.assert_close(defog(*args), vanilla(*args))


@pytest.mark.parametrize("with_mask", [False, True])
@pytest.mark.parametrize("training", [False, True])
def test_state_only_last_block_equals_all_tokens(with_mask, training):
    """``state_only=True`` computes the last block for the state tokens alone: the same state
    features (bit for bit on CPU, dropout included: the masks are the whole block's, read at the
    state rows, and the generator ends where it would), gradients equal up to summation order."""
    cfg = tiny_config(dropout=0.1)
    cfg.n_layer = 2
    m = DropSpanDecisionTransformer(OBS, ACT, cfg, max_drop_span=8).train(training)
    x = inputs(4)
    x.pop("timestep")
    mask = torch.ones(4, K, dtype=torch.bool)
    mask[0, K // 2:] = False
    kw = {"mask": mask} if with_mask else {}
    params = [p for p in m.parameters() if p.requires_grad]
    torch.manual_seed(3)
    full = m.tokens(**x, **kw)[..., 1, :]
    after_full = torch.rand(4)
    g_full = torch.autograd.grad(full.square().sum(), params, allow_unused=True)
    torch.manual_seed(3)
    state = m.tokens(**x, **kw, state_only=True)
    after_state = torch.rand(4)
    g_state = torch.autograd.grad(state.square().sum(), params, allow_unused=True)
    assert state.shape == (4, K, m.hidden_size)
    assert torch.equal(state, full)
    assert torch.equal(after_state, after_full)
    for a, b in zip(g_full, g_state):
        assert (a is None) == (b is None)
        if a is not None:
            torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-6)
    torch.manual_seed(3)
    assert torch.equal(m(**x, **kw), full)  # forward takes the state-rows path


def test_state_only_on_the_hf_trunk_is_the_state_slice():
    m = model(fast_trunk=False)
    x = inputs(2)
    x.pop("timestep")
    torch.testing.assert_close(m.tokens(**x, state_only=True), m.tokens(**x)[..., 1, :], rtol=0, atol=0)
