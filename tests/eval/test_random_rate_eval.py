"""Evaluating under an unknown link rate: a condition whose rate is drawn per episode."""
from __future__ import annotations

import json

import pytest

from torchrl_defog.drop import RandomRateDrop


@pytest.fixture(scope="module")
def tiny_final(tiny_dataset_root, tmp_path_factory):
    from torchrl_defog.configs import get_preset
    from torchrl_defog.trainers.recipe import train_run

    cfg = get_preset("tiny", dataset_root=str(tiny_dataset_root), logger="none", drop_rate_range=(0.0, 1.0))
    return train_run(cfg, tmp_path_factory.mktemp("run"), progress=False)["final"]


def test_sweep_with_a_random_rate_condition_is_reproducible(tiny_final):
    from torchrl_defog.eval import evaluate_drop_rates
    from torchrl_defog.trainers.recipe import load_agent

    agent = load_agent(tiny_final)
    conds = [0.0, RandomRateDrop(0.0, 1.0)]
    a = evaluate_drop_rates(agent.inference, "hopper", drop_rates=conds, episodes=3, seed=4, max_steps=30,
                            target_return=agent.cfg.target_return, progress=False)
    b = evaluate_drop_rates(agent.inference, "hopper", drop_rates=conds, episodes=3, seed=4, max_steps=30,
                            target_return=agent.cfg.target_return, progress=False)
    assert [e["return"] for e in a.episodes] == [e["return"] for e in b.episodes]
    assert [r["condition"] for r in a.summary()] == ["0", "U(0,1)"]
    assert a.summary()[1]["drop_rate"] == 0.5


def test_cli_random_rate(tiny_final, tmp_path, capsys):
    from torchrl_defog.cli import main

    rc = main(["eval", f"DeFog={tiny_final}", "--drop-rates", "0,0.8", "--random-rate", "0,1", "--episodes", "2",
               "--max-steps", "20", "--out", str(tmp_path), "--no-progress"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "U(0,1)" in out
    saved = json.loads((tmp_path / "DeFog.json").read_text())
    assert {e["condition"] for e in saved["episodes"]} == {"0", "0.8", "U(0,1)"}
    assert saved["train_process"]["main"]["process"]["type"] == "random_rate"
    assert (tmp_path / "drop_curve.png").stat().st_size > 0
    rc = main(["eval", f"DeFog={tiny_final}", "--random-rate", "0.9,0.1", "--out", str(tmp_path / "bad")])
    assert rc == 2
    assert "--random-rate '0.9,0.1': RandomRateDrop: low must be <= high" in capsys.readouterr().err
