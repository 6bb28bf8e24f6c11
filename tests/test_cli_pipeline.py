"""The CLI end to end on a tiny dataset: collect -> train (both stages) -> eval -> plot, quickstart."""
import json

import pytest

from torchrl_defog.cli import main


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    data = root / "data"
    assert main(["collect", "--env", "hopper", "--level", "medium", "--steps", "1200", "--out", str(data),
                 "--no-progress"]) == 0
    common = ["--preset", "tiny", "--dataset-root", str(data), "--no-progress", "--logger", "csv"]
    assert main(["train", *common, "--out", str(root / "defog")]) == 0
    assert main(["train", *common, "--method", "dt", "--out", str(root / "dt")]) == 0
    return root


def test_train_outputs(trained):
    for f in ("final.pt", "main.pt", "checkpoint.pt", "config.json"):
        assert (trained / "defog" / f).exists()
    assert json.loads((trained / "defog" / "config.json").read_text())["method"] == "defog"
    # TorchRL CSV logger wrote the losses
    assert list((trained / "defog" / "logs").rglob("loss.csv"))


def test_eval_and_plot(trained, capsys):
    out = trained / "eval"
    rc = main(["eval", f"DeFog={trained / 'defog' / 'final.pt'}", f"DT={trained / 'dt' / 'final.pt'}",
               "--drop-rates", "0,0.8", "--episodes", "2", "--max-steps", "20", "--out", str(out),
               "--no-progress"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "DeFog" in text and "DT" in text
    assert (out / "drop_curve.png").stat().st_size > 1000
    rows = json.loads((out / "DeFog.json").read_text())["summary"]
    assert [r["drop_rate"] for r in rows] == [0.0, 0.8]
    assert main(["plot", str(out / "DeFog.json"), str(out / "DT.json"), "--out", str(out / "p.png")]) == 0
    assert (out / "p.png").exists()


def test_resume_flag_and_existing_run(trained, capsys):
    common = ["train", "--preset", "tiny", "--dataset-root", str(trained / "data"), "--no-progress",
              "--out", str(trained / "defog")]
    assert main(common) == 2  # refuses to overwrite a run
    assert "--resume" in capsys.readouterr().err
    assert main([*common, "--resume"]) == 0  # already finished: resumes at the end, nothing to do


@pytest.mark.parametrize("argv, msg", [
    (["train", "--preset", "hopper-tiny", "--out", "x"], "unknown preset"),
    (["train", "--preset", "tiny", "--drop-rate", "1.5", "--out", "x"], "drop_rate"),
    (["train", "--preset", "tiny", "--target-return", "-100", "--out", "x"], "target_return"),
    (["train", "--preset", "tiny", "--set", "nope=1", "--out", "x"], "unknown config field"),
])
def test_bad_train_input(argv, msg, capsys):
    assert main(argv) == 2
    assert msg in capsys.readouterr().err


def test_bad_eval_input(trained, capsys):
    ck = str(trained / "defog" / "final.pt")
    assert main(["eval", ck, "--drop-rates", "0,1.2", "--out", str(trained / "e2")]) == 2
    assert "drop rate" in capsys.readouterr().err
    assert main(["eval", ck, "--env", "walker2d", "--out", str(trained / "e3")]) == 2
    err = capsys.readouterr().err
    assert "trained on 'hopper'" in err and "Walker2d-v5" in err
    assert main(["eval", str(trained / "missing.pt"), "--out", str(trained / "e4")]) == 2


def test_quickstart_tiny(tmp_path, capsys):
    rc = main(["quickstart", "--out", str(tmp_path / "qs"), "--preset", "tiny", "--data-steps", "1200",
               "--drop-rates", "0,0.9", "--max-steps", "15", "--episodes", "2", "--no-progress"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "DeFog (no finetune)" in out and "plot:" in out
    assert (tmp_path / "qs" / "eval" / "drop_curve.png").exists()
    # a second run reuses everything
    assert main(["quickstart", "--out", str(tmp_path / "qs"), "--preset", "tiny", "--drop-rates", "0,0.9",
                 "--max-steps", "15", "--episodes", "2", "--no-progress"]) == 0
    assert "reusing trained defog" in capsys.readouterr().out


def test_atari_through_the_cli(tmp_path, capsys):
    data = tmp_path / "data"
    assert main(["collect", "--env", "breakout", "--level", "expert", "--tiny", "--out", str(data),
                 "--no-progress"]) == 0
    assert main(["train", "--preset", "breakout-expert-small", "--dataset-root", str(data), "--out",
                 str(tmp_path / "run"), "--steps", "3", "--finetune-steps", "2", "--batch-size", "2",
                 "--no-progress", "--logger", "none"]) == 0
    assert main(["eval", str(tmp_path / "run" / "final.pt"), "--drop-rates", "0,0.8", "--episodes", "1",
                 "--max-steps", "10", "--out", str(tmp_path / "eval"), "--no-progress"]) == 0
    assert (tmp_path / "eval" / "drop_curve.png").exists()
    # a pixel checkpoint cannot act in a MuJoCo env
    assert main(["eval", str(tmp_path / "run" / "final.pt"), "--env", "hopper", "--out",
                 str(tmp_path / "e2"), "--no-progress"]) == 2
    assert "cannot act" in capsys.readouterr().err


def test_quickstart_with_the_predictor(tmp_path, capsys):
    """--predictor: a dynamics model trained beside the two runs, DeFog and DT swept with lost
    frames predicted; a rerun reuses the model."""
    import json

    from torchrl_defog.eval import DropRateSweep
    from torchrl_defog.modules import DynamicsModel

    args = ["quickstart", "--out", str(tmp_path / "qs"), "--preset", "tiny", "--data-steps", "1200",
            "--drop-rates", "0,0.9", "--max-steps", "15", "--episodes", "2", "--no-progress", "--predictor",
            "--predictor-steps", "50"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "training the dynamics model (50 steps)" in out and "3 trainings 2 at a time" in out
    header = next(line for line in out.splitlines() if line.strip().startswith("drop"))
    assert "DeFog + predictor" in header and "DT + predictor" in header
    sweep = DropRateSweep.from_json(tmp_path / "qs" / "eval" / "DeFog + predictor.json")
    assert sweep.fill is not None and "PredictedFrameTransform" in sweep.fill and "zero_span=True" in sweep.fill
    assert DynamicsModel.from_checkpoint(tmp_path / "qs" / "dynamics" / "dynamics.pt").hidden == 256
    assert json.loads((tmp_path / "qs" / "dynamics" / "dynamics.json").read_text())["config"]["steps"] == 50
    assert main(args) == 0
    assert "reusing the dynamics model" in capsys.readouterr().out


def test_quickstart_on_predicted_fills(tmp_path, capsys):
    """--fills predicted: the dynamics model first (beside DT), DeFog then trained on its fills in
    its own directory and swept with the model filling the lost frames, spans kept; a rerun
    reuses both."""
    import json

    from torchrl_defog.eval import DropRateSweep

    out_dir = tmp_path / "qs"
    args = ["quickstart", "--out", str(out_dir), "--preset", "tiny", "--data-steps", "1200",
            "--drop-rates", "0,0.9", "--max-steps", "15", "--episodes", "2", "--no-progress", "--fills", "predicted",
            "--predictor-steps", "50"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "training the dynamics model (50 steps)" in out and "3 trainings 2 at a time" in out
    assert "dropped frames predicted) once the dynamics model is saved" in out
    # DeFog starts only once the model is saved
    assert out.index("dynamics trained in") < out.index("defog_predicted trained in")
    header = next(line for line in out.splitlines() if line.strip().startswith("drop"))
    assert "DeFog, predicted fills" in header and "DT" in header and "predictor" not in header
    cfg = json.loads((out_dir / "defog_predicted" / "config.json").read_text())
    assert cfg["predictor"] == str((out_dir / "dynamics" / "dynamics.pt").resolve())
    assert not (out_dir / "defog").exists()
    sweep = DropRateSweep.from_json(out_dir / "eval" / "DeFog, predicted fills.json")
    assert "PredictedFrameTransform" in sweep.fill and "zero_span=False" in sweep.fill
    assert DropRateSweep.from_json(out_dir / "eval" / "DT.json").fill is None
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "reusing the dynamics model" in out and "reusing trained defog_predicted" in out


def test_quickstart_on_predicted_fills_one_after_the_other(tmp_path, capsys, monkeypatch):
    """--jobs 1: the model is trained before the DeFog run that reads it; the two evaluation calls
    (held and predicted frames) give one figure of every agent, drawn once."""
    from torchrl_defog.eval import plot as plot_module

    drawn = []
    draw = plot_module.plot_drop_curves

    def counting(rows, path, **kw):
        rows = list(rows)
        drawn.append(sorted({r["agent"] for r in rows}))
        return draw(rows, path, **kw)

    monkeypatch.setattr(plot_module, "plot_drop_curves", counting)
    args = ["quickstart", "--out", str(tmp_path / "qs"), "--preset", "tiny", "--data-steps", "1200",
            "--drop-rates", "0", "--max-steps", "10", "--episodes", "1", "--no-progress", "--fills", "predicted",
            "--predictor-steps", "20", "--jobs", "1", "--predictor"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert out.index("training the dynamics model") < out.index("training defog_predicted")
    assert "once the dynamics model is saved" in out
    header = next(line for line in out.splitlines() if line.strip().startswith("drop"))
    assert "DeFog, predicted fills" in header and "DT + predictor" in header
    assert drawn == [["DT", "DT + predictor", "DeFog, predicted fills", "DeFog, predicted fills (no finetune)"]]
    assert (tmp_path / "qs" / "eval" / "drop_curve.png").stat().st_size > 1000
