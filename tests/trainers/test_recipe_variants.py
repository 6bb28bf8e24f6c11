"""Run variants of the results table: Markov train-time drops (Appendix C.2), freeze-trunk-only
runs from another run's main stage (Appendix C.3) and the drop-rate schedule."""
import pytest
import torch

from torchrl_defog import MarkovDrop
from torchrl_defog.configs import get_preset
from torchrl_defog.drop import LinearDropRate
from torchrl_defog.trainers import load_checkpoint
from torchrl_defog.trainers.recipe import drop_schedule, train_run


def _cfg(root, **kw):
    return get_preset("tiny", dataset_root=str(root), logger="none", **kw)


def test_markov_drop_config_parses_and_validates():
    cfg = get_preset("walker2d-expert-base", markov_drop="0.2, 0.9")  # as `--set` passes it
    assert cfg.markov_drop == (0.2, 0.9)
    assert get_preset("tiny", markov_drop=[0.3, 0.9]).markov_drop == (0.3, 0.9)
    assert cfg.replace().markov_drop == (0.2, 0.9)  # survives to_dict / from_dict (json lists)
    with pytest.raises(ValueError, match="markov_drop must be two rates"):
        get_preset("tiny", markov_drop="0.2")
    with pytest.raises(ValueError, match="markov_drop must be two rates"):
        get_preset("tiny", markov_drop="a,b")
    with pytest.raises(ValueError, match="markov_drop p2"):
        get_preset("tiny", markov_drop=(0.2, 1.5))
    with pytest.raises(ValueError, match="cannot be combined"):
        get_preset("tiny", markov_drop=(0.2, 0.9), drop_rate_start=0.0)


def test_drop_schedule_variants():
    base = get_preset("hopper-expert-base")
    assert drop_schedule(base) == 0.9
    m = drop_schedule(base.replace(markov_drop=(0.2, 0.9)))
    assert isinstance(m, MarkovDrop) and (m.p_keep_to_drop, m.p_drop_to_drop) == (0.2, 0.9)
    s = drop_schedule(base.replace(drop_rate_start=0.0))
    assert isinstance(s, LinearDropRate) and s.start == 0.0 and s.end == 0.9
    assert s.n_updates == base.steps // base.update_interval


def test_markov_run_trains_the_main_stage_under_markov_and_finetunes_bernoulli(tiny_dataset_root, tmp_path, monkeypatch):
    import torchrl_defog.data as data_mod

    seen = {}
    real = data_mod.make_defog_buffer

    def spy(*args, **kw):
        rb = real(*args, **kw)
        seen["rb"], seen["drop_rate"] = rb, kw["drop_rate"]
        return rb

    monkeypatch.setattr(data_mod, "make_defog_buffer", spy)
    out = train_run(_cfg(tiny_dataset_root, markov_drop=(0.2, 0.9)), tmp_path / "m", progress=False)
    assert isinstance(seen["drop_rate"], MarkovDrop) and (seen["drop_rate"].p_keep_to_drop, seen["drop_rate"].p_drop_to_drop) == (0.2, 0.9)
    # after the switch the sampler draws the finetune stage's Bernoulli mask
    proc = seen["rb"].sampler.process
    assert not isinstance(proc, MarkovDrop) and proc.p == pytest.approx(0.8)
    assert tuple(load_checkpoint(out["final"])["config"]["markov_drop"]) == (0.2, 0.9)


@pytest.mark.parametrize("train", [("drop_span",), ("action_head",)])
def test_init_from_main_runs_only_the_freeze_trunk_stage(tiny_dataset_root, tmp_path, train):
    ref = train_run(_cfg(tiny_dataset_root), tmp_path / "ref", progress=False)
    cfg = _cfg(tiny_dataset_root, steps=0, init_from=str(ref["main"]), finetune_train=train)
    out = train_run(cfg, tmp_path / "ft", progress=False)
    main = load_checkpoint(ref["main"])["policy_state"]
    start = load_checkpoint(out["main"])["policy_state"]
    final = load_checkpoint(out["final"])["policy_state"]
    assert all(torch.equal(main[k], start[k]) for k in main), "the run did not start from init_from's weights"
    changed = {k for k in main if not torch.equal(main[k], final[k])}
    assert changed
    part = "drop_span" if train == ("drop_span",) else "action_layer"
    assert all(part in k for k in changed), sorted(changed)
    assert load_checkpoint(out["final"])["step"] == cfg.finetune_steps


def test_init_from_refuses_other_model_sizes(tiny_dataset_root, tmp_path):
    ref = train_run(_cfg(tiny_dataset_root, steps=4, finetune_steps=0), tmp_path / "ref", progress=False)
    with pytest.raises(ValueError, match=r"other model sizes: .*n_embd 16 there, 32 here"):
        train_run(_cfg(tiny_dataset_root, hidden=32, steps=0, init_from=str(ref["final"])), tmp_path / "b", progress=False)
    with pytest.raises(Exception, match="ref2"):
        train_run(_cfg(tiny_dataset_root, steps=0, init_from=str(tmp_path / "ref2.pt")), tmp_path / "c", progress=False)
