"""Runs whose train-time rate is drawn per trajectory (drop_rate_range): both stages use it, the
checkpoint keeps it, and sweeps record how the agent was trained (exact --resume: test_recipe.py)."""
from __future__ import annotations

import pytest
import torch

from torchrl_defog.configs import get_preset
from torchrl_defog.drop import RandomRateDrop
from torchrl_defog.trainers import OfflineTrainer, load_checkpoint
from torchrl_defog.trainers.recipe import load_agent, train_run

RANGES = dict(drop_rate_range=(0.0, 1.0), finetune_drop_rate_range=(0.5, 1.0), drop_rate_window=4)


def _cfg(root, **kw):
    return get_preset("tiny", dataset_root=str(root), logger="none", **{**RANGES, **kw})


def _policy_equal(a, b):
    sa, sb = load_checkpoint(a)["policy_state"], load_checkpoint(b)["policy_state"]
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


@pytest.fixture
def samplers(monkeypatch):
    seen = []
    real = OfflineTrainer.next_batch

    def spy(self):
        seen.append((self.stage, self.replay_buffer.sampler.process))
        return real(self)

    monkeypatch.setattr(OfflineTrainer, "next_batch", spy)
    return seen


def test_both_stages_draw_a_rate_per_trajectory(tiny_dataset_root, tmp_path, samplers):
    out = train_run(_cfg(tiny_dataset_root), tmp_path / "run", progress=False)
    main = {p for s, p in samplers if s == "main" and p is not None}  # None: before the first draw
    ft = {p for s, p in samplers if s == "finetune"}
    assert main == {RandomRateDrop(0.0, 1.0, window=4)}
    assert ft == {RandomRateDrop(0.5, 1.0, window=4)}
    ck = load_checkpoint(out["checkpoint"])
    assert ck["trainer"]["sampler"]["process"] == {"type": "random_rate", "low": 0.5, "high": 1.0, "window": 4,
                                                   "burst_length": None}
    assert tuple(ck["config"]["drop_rate_range"]) == (0.0, 1.0)
    # what a sweep records: the main snapshot has no freeze-trunk stage
    final, main_agent = load_agent(out["final"]), load_agent(out["main"])
    assert final.train_process["finetune"]["process"]["low"] == 0.5
    assert "finetune" not in main_agent.train_process
    assert main_agent.train_process["main"]["process"]["type"] == "random_rate"
    assert load_agent(train_run(_cfg(tiny_dataset_root, method="dt", drop_rate_range=None,
                                     finetune_drop_rate_range=None, drop_rate_window=None),
                                tmp_path / "dt", progress=False)["final"]).train_process == {"main": None}


def test_a_random_rate_differs_from_the_constant_rate(tiny_dataset_root, tmp_path):
    a = train_run(_cfg(tiny_dataset_root), tmp_path / "a", progress=False)
    b = train_run(get_preset("tiny", dataset_root=str(tiny_dataset_root), logger="none"), tmp_path / "b",
                  progress=False)
    assert not _policy_equal(a["main"], b["main"])


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match=r"drop_rate_range must be \(low, high\) with low <= high"):
        get_preset("tiny", drop_rate_range=(0.9, 0.1))
    with pytest.raises(ValueError, match="drop_rate_range high"):
        get_preset("tiny", drop_rate_range=(0.1, 1.5))
    with pytest.raises(ValueError, match="cannot be combined with markov_drop"):
        get_preset("tiny", drop_rate_range=(0.0, 1.0), markov_drop=(0.2, 0.9))
    with pytest.raises(ValueError, match="drop_rate_window must be an integer >= 1"):
        get_preset("tiny", drop_rate_range=(0.0, 1.0), drop_rate_window=0)
    with pytest.warns(UserWarning, match="drop_rate_window is set but neither"):
        get_preset("tiny", drop_rate_window=5)
    with pytest.raises(ValueError, match="method 'dt' does not read drop_rate_range"):
        from torchrl_defog.trainers.algorithms import get_method

        get_method("dt").check_fields(get_preset("tiny", method="dt", drop_rate_range=(0.0, 1.0)))


def test_cli_set_parses_the_range(tiny_dataset_root, tmp_path):
    from torchrl_defog.cli import main

    rc = main(["train", "--preset", "tiny", "--dataset-root", str(tiny_dataset_root), "--out", str(tmp_path / "c"),
               "--steps", "4", "--finetune-steps", "2", "--set", "drop_rate_range=0.2,0.7",
               "--set", "finetune_drop_rate_range=0,1", "--no-progress"])
    assert rc == 0
    cfg = load_checkpoint(tmp_path / "c" / "final.pt")["config"]
    assert tuple(cfg["drop_rate_range"]) == (0.2, 0.7) and tuple(cfg["finetune_drop_rate_range"]) == (0.0, 1.0)
