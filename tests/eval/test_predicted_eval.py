"""evaluate_drop_rates / defog eval with a predictor: the policy sees predicted frames, recorded."""
import torch

from torchrl_defog.envs import PredictedFrameTransform
from torchrl_defog.eval import evaluate_drop_rates
from torchrl_defog.modules import DynamicsModel


def recording_policy(seen):
    def policy(td):
        seen.append(td["observation"].clone())
        return td.set("action", torch.zeros(*td.batch_size, 3))
    return policy


def repeats(seen) -> int:
    """How often a sub-env's observation equals its previous one (a held frame)."""
    obs = torch.stack(seen)
    return int((obs[1:] == obs[:-1]).all(-1).sum())


def test_the_policy_sees_predicted_frames_and_the_sweep_records_the_fill():
    torch.manual_seed(0)
    model = DynamicsModel(11, 3, hidden=16, depth=1)
    held, filled = [], []
    plain = evaluate_drop_rates(recording_policy(held), "hopper", drop_rates=[0.8], episodes=2, max_steps=15,
                                progress=False)
    sweep = evaluate_drop_rates(recording_policy(filled), "hopper", drop_rates=[0.8], episodes=2, max_steps=15,
                                progress=False, fill_transform=lambda: PredictedFrameTransform(model))
    assert repeats(held) > 5 and repeats(filled) == 0
    assert plain.fill is None and sweep.fill.startswith("PredictedFrameTransform(")


def test_defog_eval_refuses_zero_span_without_a_predictor(capsys, tmp_path):
    from torchrl_defog.cli import main

    assert main(["eval", str(tmp_path / "x.pt"), "--zero-span", "--out", str(tmp_path)]) == 2
    assert "--zero-span sets the span of predicted frames: it needs --predictor" in capsys.readouterr().err
