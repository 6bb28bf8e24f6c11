"""examples/td3bc_masked.py: TorchRL's TD3BCLoss trained on the frame-dropped buffer."""
import importlib.util
import math
import sys
from pathlib import Path

import pytest
import torch

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "td3bc_masked.py"


@pytest.fixture(scope="module")
def example():
    spec = importlib.util.spec_from_file_location("td3bc_masked", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    yield module
    sys.modules.pop(spec.name, None)


def test_main_trains_and_evaluates_on_synthetic_data(example):
    args = example.parse_args(
        ["--steps", "6", "--batch-size", "32", "--synthetic-size", "600", "--update-interval", "2",
         "--hidden", "32", "--log-every", "3", "--threads", "1", "--eval-episodes", "1",
         "--eval-drop-rates", "0.5", "--eval-max-steps", "20"]
    )
    assert args.eval_drop_rates == [0.5] and args.steps == 6
    out = example.main(args)
    assert out["mask_draws"] == 3  # re-drawn every 2 batches
    assert all(math.isfinite(v) for v in out["losses"].values())
    assert set(out["losses"]) == {"loss_qvalue", "loss_actor", "bc_loss"}
    assert set(out["eval"]) == {0.5} and math.isfinite(out["eval"][0.5])
    action = out["actor"](example.synthetic_dataset(4)[:4].select("observation"))["action"]
    assert action.shape == (4, 3) and (action.abs() <= 1).all()


def test_synthetic_dataset_is_ted(example):
    from torchrl_defog.data import make_defog_buffer

    data = example.synthetic_dataset(250, episode_len=100)
    assert data["next", "done"].sum() == 3  # 100 + 100 + 50
    rb = make_defog_buffer(data, context_len=1, batch_size=8, drop_next=True, seed=0)
    batch = rb.sample()
    assert {("next", "drop_span"), ("next", "observation"), "return_to_go"} <= set(batch.keys(True, True))
    assert batch["observation"].dtype == torch.float32
