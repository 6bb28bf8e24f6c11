"""examples/torchrl_dt_drop_in.py: TorchRL's dt.py layout with DeFog in it, at tiny size: trains,
evaluates at drop 0 and 0.8, compiled and eager; the pieces it swaps in behave as marked."""
import importlib.util
import math
import sys
from pathlib import Path

import pytest
import torch

PATH = Path(__file__).parents[1] / "examples" / "torchrl_dt_drop_in.py"


@pytest.fixture(scope="module")
def ex():
    spec = importlib.util.spec_from_file_location("torchrl_dt_drop_in", PATH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def _cfg(ex, root, **kw):
    base = dict(dataset_root=str(root / "data"), dataset_steps=800, out=str(root), steps=4, batch_size=4,
                n_embd=16, n_layer=1, stacked_frames=5, warmup_steps=2, eval_steps=15, eval_episodes=1,
                log_interval=0)
    return ex.Config(**{**base, **kw})


def test_trains_and_evaluates_eager_and_compiled(ex, tmp_path):
    # dropout 0: inductor draws its own dropout masks, so only a dropout-free step is comparable
    eager = ex.main(_cfg(ex, tmp_path, dropout=0.0))
    assert list(eager["returns"]) == [0.0, 0.8] and all(math.isfinite(r) for r in eager["returns"].values())
    assert len(eager["losses"]) == 4 and all(math.isfinite(v) for v in eager["losses"])
    compiled = ex.main(_cfg(ex, tmp_path, dropout=0.0, compile=True))
    assert compiled["losses"] == pytest.approx(eager["losses"], rel=1e-4, abs=1e-5)


def test_the_env_drops_frames_the_model_reads(ex, tmp_path):
    from torchrl.envs.utils import check_env_specs

    cfg = _cfg(ex, tmp_path)
    env = ex.make_env(cfg, torch.zeros(11), torch.ones(11), drop_rate=0.8, seed=3)
    check_env_specs(env)
    td = env.rollout(12, break_when_any_done=False)
    spans = td["drop_span"].squeeze(-1)
    assert spans.max() > 0  # frames were lost
    # the window's last slot is the held frame and its span: the stacked entries see the drops
    assert torch.equal(td["observation_cat"][:, -1], td["observation"])
    assert torch.equal(td["drop_span_cat"][:, -1, 0], spans)
    # appended after CatFrames (the "append it anywhere" trap) it is refused, not silent
    from torchrl_defog.envs import FrameDropTransform
    from torchrl_defog.envs.frame_drop import FrameDropPlacementError

    with pytest.raises(FrameDropPlacementError, match="placed after UnsqueezeTransform"):
        ex.make_env(cfg, torch.zeros(11), torch.ones(11), drop_rate=0.0, seed=3).append_transform(
            FrameDropTransform(drop_rate=0.5, in_keys=["observation", "return_to_go"]))


def test_the_buffer_speaks_dt_py_keys(ex, tmp_path):
    buffer, loc, std, data = ex.make_offline_replay_buffer(_cfg(ex, tmp_path, drop_rate=0.8))
    batch = buffer.sample()
    assert {"observation_cat", "action_cat", "return_to_go_cat", "drop_span_cat"} <= set(batch.keys())
    assert "drop_span" not in batch.keys() and "observation" not in batch.keys()
    assert batch["drop_span_cat"].max() > 0
    # reward scaling as dt.py: return-to-go in thousands
    assert float(batch["return_to_go_cat"].abs().max()) < float(data["return_to_go"].abs().max())
