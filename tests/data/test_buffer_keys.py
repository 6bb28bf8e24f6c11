"""Entry names of the frame-dropped buffer, as TorchRL names them (issue #22, item 6).

The sampler's entries are in the data before the replay buffer's transforms run (so TorchRL's
sota ``dt.py`` ``RenameTransform`` to ``*_cat`` renames them for good), and the names are
TorchRL-style configurable keys (``FrameDropSampler.set_keys`` / ``make_defog_buffer(keys=...)``).
"""
import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.data import TensorDictReplayBuffer, TensorStorage
from torchrl.envs.transforms import Compose, ExcludeTransform, RenameTransform, Transform
from torchrl.objectives import DTLoss

from torchrl_defog.data import FrameDropSampler, FrameDropStorage, make_defog_buffer, make_transition_buffer

from .test_sampler import MASK, check_batch, index_coded

CAT = {"observation": "observation_cat", "action": "action_cat", "return_to_go": "return_to_go_cat"}
KW = dict(context_len=6, batch_size=16, drop_rate=0.6, update_interval=2, seed=3)


def dt_data(lengths=(4, 30, 17, 40), obs_dim=3):
    """An index-coded dataset with the ``("next", "return_to_go")`` TorchRL's dt.py renames."""
    data = index_coded(list(lengths), obs_dim=obs_dim)
    data["next", "return_to_go"] = data["return_to_go"] - 1
    return data


def dt_rename(extra_in=(), extra_out=()):
    """The ``RenameTransform`` of TorchRL's sota ``decision_transformer/utils.py`` (plus extras)."""
    return RenameTransform(
        in_keys=["action", "observation", "return_to_go", ("next", "return_to_go"), ("next", "observation"),
                 *extra_in],
        out_keys=["action_cat", "observation_cat", "return_to_go_cat", ("next", "return_to_go_cat"),
                  ("next", "observation_cat"), *extra_out],
    )


def renamed_entries(names):
    """``{default entry: its name}`` of a sample under ``set_keys(**names)`` (with the ``("next", ...)``
    twins of the renamed dataset entries, as ``dt_data`` has them)."""
    default = {"mask": MASK}
    full = {default.get(k, k): v for k, v in names.items()}
    for key in ("observation", "return_to_go"):
        if key in names:
            full["next", key] = ("next", names[key])
    return full


def keys_of(td):
    return set(td.keys(True, True))


def assert_same_values(renamed, default, names):
    """``renamed[names[k]] == default[k]`` for every entry of ``default``."""
    assert len(keys_of(renamed)) == len(keys_of(default))
    for key in keys_of(default):
        assert torch.equal(renamed[names.get(key, key)], default[key]), key


def test_dt_rename_transform_leaves_no_stray_drop_span():
    seen = {}

    class Spy(Transform):
        def forward(self, td):
            seen["keys"] = keys_of(td)
            return td

    transform = Compose(dt_rename(["drop_span"], ["drop_span_cat"]), ExcludeTransform(("next", "observation_cat")),
                        Spy())
    data = dt_data()
    rb = make_defog_buffer(data, transform=transform, **KW)
    default = make_defog_buffer(data, **KW)
    for _ in range(3):
        batch, ref = rb.sample(), default.sample()
        assert "drop_span_cat" in batch.keys() and "drop_span" not in batch.keys()
        assert not {"observation", "action", "return_to_go", ("next", "return_to_go")} & keys_of(batch)
        assert torch.equal(batch["drop_span_cat"], ref["drop_span"])
        assert torch.equal(batch["observation_cat"], ref["observation"])
        assert torch.equal(batch["return_to_go_cat"], ref["return_to_go"])
        assert torch.equal(batch[MASK], ref[MASK]) and torch.equal(batch["index"], ref["index"])
        assert (batch["drop_span_cat"] > 0).any()
    # the transforms see every entry but the buffer's own "index"
    assert {"drop_span_cat", "frame_dropped", MASK} <= seen["keys"] and "index" not in seen["keys"]


def test_rename_transform_renames_the_mask_and_frame_dropped_too():
    rename = RenameTransform(in_keys=[MASK, "frame_dropped"], out_keys=["mask_cat", "frame_dropped_cat"])
    data = dt_data()
    batch = make_defog_buffer(data, transform=rename, **KW).sample()
    ref = make_defog_buffer(data, **KW).sample()
    assert MASK not in keys_of(batch) and "frame_dropped" not in batch.keys()  # (an empty "collector" stays)
    assert torch.equal(batch["mask_cat"], ref[MASK]) and not batch["mask_cat"].all()
    assert torch.equal(batch["frame_dropped_cat"], ref["frame_dropped"])


def test_the_info_holds_only_the_index():
    rb = make_defog_buffer(dt_data(), **KW)
    batch, info = rb.sample(return_info=True)
    assert set(info) == {"index"}
    assert torch.equal(torch.as_tensor(info["index"]), batch["index"])


@pytest.mark.parametrize("late", [False, True])
def test_set_keys_renames_the_outputs(late):
    names = {"drop_span": "drop_span_cat", "frame_dropped": ("defog", "dropped"), "mask": "mask", **CAT}
    data = dt_data()
    if late:  # set on a buffer that already sampled: the sampler's state is not touched
        rb = make_defog_buffer(data, **KW)
        rb.sample()
        rb.sampler.set_keys(**names)
        default = make_defog_buffer(data, **KW)
        default.sample()
    else:
        rb = make_defog_buffer(data, keys=names, **KW)
        default = make_defog_buffer(data, **KW)
    assert rb.sampler.tensor_keys.frame_dropped == ("defog", "dropped")
    full = renamed_entries(names)
    for _ in range(3):
        batch, ref = rb.sample(), default.sample()
        assert_same_values(batch, ref, full)
        assert not {"drop_span", "frame_dropped", "observation", "action", "return_to_go", MASK} & keys_of(batch)
    # the index-coded invariants hold under the new names
    back = batch.clone()
    for default_key, new in full.items():
        back.rename_key_(new, default_key)
    check_batch(back, rb.sampler, KW["context_len"])
    # None puts a key back to its default
    rb.sampler.set_keys(**{k: None for k in names})
    assert_same_values(rb.sample(), default.sample(), {})


def test_set_keys_rejects_unknown_names_and_absent_entries():
    sampler = FrameDropSampler(4)
    with pytest.raises(ValueError, match="accepted keys"):
        sampler.set_keys(spans="x")
    with pytest.raises(ValueError, match="accepted keys"):
        make_defog_buffer(dt_data(), keys={"index": "i"}, **KW)
    data = dt_data().exclude("action")
    rb = make_defog_buffer(data, keys={"action": "action_cat"}, **KW)
    with pytest.raises(KeyError, match="renames the sample"):
        rb.sample()


def test_mask_key():
    data = dt_data()
    by_arg = make_defog_buffer(data, mask_key="valid", **KW)
    by_keys = make_defog_buffer(data, keys={"mask": ("defog", "valid")}, **KW)
    ref = make_defog_buffer(data, **KW).sample()
    assert by_arg.sampler.tensor_keys.mask == by_arg.sampler.mask_key == "valid"
    a, b = by_arg.sample(), by_keys.sample()
    assert "collector" not in a.keys() and "collector" not in b.keys()
    assert torch.equal(a["valid"], ref[MASK]) and torch.equal(b["defog", "valid"], ref[MASK])
    assert not ref[MASK].all()
    # a TorchRL loss pointed at the renamed mask leaves the padding out
    torch.manual_seed(0)
    actor = TensorDictModule(torch.nn.Linear(3, 1), in_keys=["observation"], out_keys=["action"])
    loss_fn = DTLoss(actor)
    loss_fn.loss_mask_key = "valid"
    with torch.no_grad():
        err = (actor.module(a["observation"]) - a["action"]).pow(2).squeeze(-1)
        assert torch.allclose(loss_fn(a)["loss"], err[a["valid"]].mean())
        assert torch.allclose(DTLoss(actor)(ref)["loss"], loss_fn(a)["loss"])
    # the setter of the sampler's mask_key is set_keys(mask=...)
    by_arg.sampler.mask_key = ("collector", "valid")
    assert by_arg.sample()["collector", "valid"].dtype == torch.bool


def _dt_actor(in_keys):
    from torchrl.modules import DTActor

    cfg = dict(n_embd=16, n_layer=1, n_head=1, n_inner=32, activation="relu", n_positions=32,
               resid_pdrop=0.0, attn_pdrop=0.0)
    torch.manual_seed(0)
    return TensorDictModule(DTActor(state_dim=3, action_dim=1, transformer_config=cfg), in_keys=in_keys,
                            out_keys=["action"])


@pytest.mark.parametrize("how", ["set_keys", "rename_transform"])
def test_torchrl_dtloss_on_cat_keys(how):
    data = dt_data()
    if how == "set_keys":
        rb = make_defog_buffer(data, keys={**CAT, "drop_span": "drop_span_cat"}, **KW)
    else:
        rb = make_defog_buffer(data, transform=dt_rename(["drop_span"], ["drop_span_cat"]), **KW)
    batch = rb.sample()
    # TorchRL's sota dt.py: the actor reads the *_cat keys, the loss's target is "action_cat"
    actor = _dt_actor(["observation_cat", "action_cat", "return_to_go_cat"])
    loss_fn = DTLoss(actor)
    loss_fn.set_keys(action_target="action_cat")
    loss = loss_fn(batch)["loss"]
    assert loss.isfinite()
    loss.backward()
    # the same loss as the default names give
    ref_batch = make_defog_buffer(data, **KW).sample()
    ref = DTLoss(_dt_actor(["observation", "action", "return_to_go"]))(ref_batch)["loss"]
    assert torch.allclose(loss.detach(), ref.detach())


def test_defog_policy_reads_the_renamed_drop_span():
    from torchrl_defog.modules import DeFogActor, make_defog_policy

    cfg = DeFogActor.default_config()
    cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 16, 1, 1, 32
    torch.manual_seed(0)
    net = DeFogActor(3, 1, cfg).eval()
    names = {**CAT, "drop_span": "drop_span_cat"}
    batch = make_defog_buffer(dt_data(), keys=names, **KW).sample()
    ref = make_defog_buffer(dt_data(), **KW).sample()
    policy = make_defog_policy(net, **{f"{k}_key": v for k, v in names.items()}, out_action_key="action_pred")
    out = policy(batch.copy())["action_pred"]
    assert torch.equal(out, make_defog_policy(net, out_action_key="action_pred")(ref.copy())["action_pred"])


def test_drop_action_and_drop_next_follow_the_keys():
    data = dt_data()
    names = {"action": "action_cat", "drop_span": "drop_span_cat", "frame_dropped": "frame_dropped_cat",
             "observation": "observation_cat"}
    kw = dict(context_len=5, batch_size=32, drop_rate=0.7, seed=0, drop_action=True)
    batch = make_defog_buffer(data, keys=names, **kw).sample()
    ref = make_defog_buffer(data, **kw).sample()
    assert torch.equal(batch["action_cat"], ref["action"])  # the held action
    assert torch.equal(batch["action_target"], ref["action_target"])  # the true one
    a = make_transition_buffer(data, batch_size=64, drop_rate=0.6, seed=0, keys=names).sample()
    b = make_transition_buffer(data, batch_size=64, drop_rate=0.6, seed=0).sample()
    full = {**renamed_entries(names), ("next", "drop_span"): ("next", "drop_span_cat"),
            ("next", "frame_dropped"): ("next", "frame_dropped_cat")}
    assert_same_values(a, b, full)
    assert b["next", "frame_dropped"].any()


def test_plain_tensor_storage_reports_the_renamed_entries_in_the_info():
    data = dt_data()
    sampler = FrameDropSampler(4, drop_rate=0.5, seed=0, keys={"drop_span": "span", "mask": "valid"})
    rb = TensorDictReplayBuffer(storage=TensorStorage(data), sampler=sampler, batch_size=8)
    batch, info = rb.sample(return_info=True)
    assert set(info) == {"index", "span", "valid"}
    assert torch.equal(batch["span"].squeeze(-1), sampler.drop_span[batch["index"]].masked_fill(~batch["valid"], 0))
    assert "drop_span" not in batch.keys() and "collector" not in batch.keys()


def test_state_dict_and_resume_are_unaffected(tmp_path):
    data = dt_data()
    names = {**CAT, "drop_span": "drop_span_cat", "mask": "mask"}
    rb = make_defog_buffer(data, keys=names, **KW)
    default = make_defog_buffer(data, **KW)
    for _ in range(3):
        rb.sample(), default.sample()
    state = rb.state_dict()
    ref_state = default.state_dict()
    assert set(state["_sampler"]) == set(ref_state["_sampler"])
    for key, value in ref_state["_sampler"].items():
        assert (torch.equal(state["_sampler"][key], value) if isinstance(value, torch.Tensor)
                else state["_sampler"][key] == value), key
    rb.dumps(tmp_path / "rb")
    expected = [rb.sample() for _ in range(5)]
    # a buffer with other names resumes the same batches under its own names, and back
    fresh_default = make_defog_buffer(data, **{**KW, "seed": 99})
    fresh_default.load_state_dict(state)
    fresh_named = make_defog_buffer(data, keys=names, **{**KW, "seed": 98})
    fresh_named.loads(tmp_path / "rb")
    assert fresh_named.sampler.tensor_keys.drop_span == "drop_span_cat"
    full = renamed_entries(names)
    for exp in expected:
        assert_same_values(exp, fresh_default.sample(), full)
        assert_same_values(fresh_named.sample(), exp.clone(), {})


def test_prefetched_batches_keep_the_names():
    rb = make_defog_buffer(dt_data(), keys={"drop_span": "drop_span_cat"}, prefetch=2, **KW)
    for _ in range(6):
        batch = rb.sample()
        assert "drop_span_cat" in batch.keys() and "drop_span" not in batch.keys()


def test_storage_reads_by_index_use_the_names():
    rb = make_defog_buffer(dt_data(), keys={"observation": "observation_cat", "drop_span": "drop_span_cat"}, **KW)
    rb.sample()
    out = rb[torch.arange(10)]
    assert {"observation_cat", "drop_span_cat"} <= keys_of(out) and "observation" not in out.keys()
    assert "observation" in rb.storage[:].keys()  # raw reads keep the dataset's names
    assert isinstance(rb.storage, FrameDropStorage)
