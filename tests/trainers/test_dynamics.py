"""The dynamics model, its loss, its training stage, its checkpoint and `defog dynamics`."""
import json

import pytest
import torch
from tensordict import TensorDict

from torchrl_defog.data import load_dataset
from torchrl_defog.errors import CheckpointError
from torchrl_defog.io import save_checkpoint
from torchrl_defog.modules import DynamicsModel
from torchrl_defog.objectives import DynamicsLoss
from torchrl_defog.trainers.dynamics import DynamicsConfig, open_loop_error, split_episodes, train_dynamics


def linear_data(n_ep=12, length=40, seed=0):
    """Episodes of a known linear system s' = A s + B a (what a model can learn exactly)."""
    g = torch.Generator().manual_seed(seed)
    A = torch.tensor([[0.95, 0.1, 0.0], [-0.1, 0.95, 0.0], [0.0, 0.0, 0.9]])
    B = torch.tensor([[0.1, 0.0], [0.0, 0.1], [0.05, -0.05]])
    obs, act, nxt, ep = [], [], [], []
    for e in range(n_ep):
        s = torch.randn(3, generator=g)
        for _ in range(length):
            a = torch.rand(2, generator=g) * 2 - 1
            s2 = A @ s + B @ a
            obs.append(s), act.append(a), nxt.append(s2), ep.append(e)
            s = s2
    n = len(obs)
    return TensorDict({"observation": torch.stack(obs), "action": torch.stack(act), "episode": torch.tensor(ep),
                       ("next", "observation"): torch.stack(nxt), ("next", "reward"): torch.stack(obs)[:, :1],
                       ("next", "done"): (torch.arange(n) % length == length - 1).unsqueeze(-1)}, [n])


def test_split_is_by_whole_episodes_and_seeded():
    data = linear_data()
    train, held = split_episodes(data, 0.25, seed=3)
    assert set(train["episode"].tolist()).isdisjoint(held["episode"].tolist())
    assert len(set(held["episode"].tolist())) == 3 and train.shape[0] + held.shape[0] == data.shape[0]
    assert torch.equal(split_episodes(data, 0.25, seed=3)[1]["episode"], held["episode"])
    with pytest.raises(ValueError, match="needs at least 2"):
        split_episodes(data[:40], 0.5)


def test_training_beats_holding_the_frame_on_held_out_episodes():
    model, report = train_dynamics(linear_data(), DynamicsConfig(hidden=32, depth=2, steps=600, horizon=10,
                                                                 holdout=0.25, ensemble_size=2), progress=False)
    ol = report["open_loop"]
    assert ol["k"] == list(range(1, 11)) and ol["windows"] > 0
    assert ol["model"][0] < 0.05 * ol["hold"][0]  # one step
    assert ol["model"][-1] < 0.5 * ol["hold"][-1]  # ten steps open loop
    assert report["val_curve"][-1][1] < report["val_curve"][0][1] or len(report["val_curve"]) == 1
    # the ensemble reports a spread; one member none
    _, spread, _ = model.predict(torch.randn(4, 3), torch.rand(4, 2))
    assert spread.shape == (4, 3) and (spread > 0).all()
    single = DynamicsModel(3, 2)
    assert (single.predict(torch.randn(4, 3), torch.rand(4, 2))[1] == 0).all()


def test_open_loop_hold_error_is_the_mean_squared_step():
    data = linear_data()
    model = DynamicsModel(3, 2, hidden=4, depth=1)
    out = open_loop_error(model, data, horizon=3)
    step = ((data["next", "observation"] - data["observation"]) / model.obs_scale).pow(2).mean()
    assert out["hold"][0] == pytest.approx(float(step), rel=0.05)
    with pytest.raises(ValueError, match="no episode of the data has 50 steps"):
        open_loop_error(model, data, horizon=50)


def test_loss_keys_and_reward_head():
    model = DynamicsModel(3, 2, hidden=8, depth=1, predict_reward=True)
    loss = DynamicsLoss(model)
    td = linear_data()[:16].rename_key_("observation", "obs")
    loss.set_keys(observation="obs")
    out = loss(td)
    assert set(out.keys()) == {"loss_dynamics", "loss_reward"}
    out["loss_dynamics"].backward()
    assert model.head.weight.grad is not None
    with pytest.raises(TypeError, match="expects a DynamicsModel"):
        DynamicsLoss(torch.nn.Linear(2, 2))


def test_checkpoint_round_trip_is_weights_only(tmp_path):
    torch.manual_seed(0)
    model = DynamicsModel(3, 2, hidden=8, depth=2, ensemble_size=3, predict_reward=True)
    model.set_normalisation(torch.randn(50, 3), torch.randn(50, 3), torch.randn(50, 1))
    path = model.save(tmp_path / "dyn.pt", report={"k": [1, 2]})
    raw = torch.load(path, weights_only=True)  # nothing in it needs code to load
    assert raw["report"] == {"k": [1, 2]}
    back = DynamicsModel.from_checkpoint(path)
    x, a = torch.randn(5, 3), torch.rand(5, 2)
    for got, want in zip(back.predict(x, a), model.predict(x, a)):
        torch.testing.assert_close(got, want)
    save_checkpoint(tmp_path / "other.pt", {"policy_state": {}})
    with pytest.raises(CheckpointError, match="is not a dynamics-model checkpoint"):
        DynamicsModel.from_checkpoint(tmp_path / "other.pt")


def test_bad_shapes_and_arguments():
    model = DynamicsModel(3, 2)
    with pytest.raises(ValueError, match=r"expected observation \[\.\.\., 3\] and action \[\.\.\., 2\]"):
        model.predict(torch.randn(4, 3), torch.rand(4, 3))
    with pytest.raises(ValueError, match="ensemble_size must be an integer >= 1"):
        DynamicsModel(3, 2, ensemble_size=0)
    with pytest.raises(ValueError, match="holdout must be in"):
        DynamicsConfig(holdout=1.0)


def test_defog_dynamics_command(tiny_dataset_root, tmp_path, capsys):
    from torchrl_defog.cli import main

    out = tmp_path / "dyn"
    rc = main(["dynamics", "--env", "hopper", "--level", "medium", "--dataset-root", str(tiny_dataset_root),
               "--out", str(out), "--steps", "30", "--hidden", "16", "--depth", "1", "--horizon", "5",
               "--no-progress"])
    assert rc == 0
    report = json.loads((out / "dynamics.json").read_text())
    assert report["open_loop"]["k"] == [1, 2, 3, 4, 5] and report["dataset"] == "defog/hopper/medium-v0"
    model = DynamicsModel.from_checkpoint(out / "dynamics.pt")
    assert model.hidden == 16 and (model.obs_scale != 1).any()  # the normalisation travels with it
    assert "open-loop error on held-out episodes" in capsys.readouterr().out


def test_a_defog_run_trains_on_predicted_fills(tiny_dataset_root, tmp_path):
    from torchrl_defog.configs import get_preset
    from torchrl_defog.trainers.recipe import train_run

    data = load_dataset("defog/hopper/medium-v0", root=tiny_dataset_root)
    model, _ = train_dynamics(data, DynamicsConfig(hidden=16, depth=1, steps=20, horizon=3), progress=False)
    path = model.save(tmp_path / "dyn.pt")
    cfg = get_preset("tiny", dataset_root=str(tiny_dataset_root), logger="none", predictor=str(path))
    train_run(cfg, tmp_path / "run", progress=False)
    assert (tmp_path / "run" / "final.pt").exists()
    with pytest.raises(ValueError, match="does not combine with max_delay"):
        get_preset("tiny", predictor=str(path), max_delay=2)
    dt = get_preset("tiny", dataset_root=str(tiny_dataset_root), logger="none", method="dt", predictor=str(path))
    with pytest.raises(ValueError, match="predictor"):
        train_run(dt, tmp_path / "dt", progress=False)


def test_an_interrupted_stage_resumes_to_the_uninterrupted_weights(tmp_path, monkeypatch):
    data = linear_data()
    cfg = DynamicsConfig(hidden=16, depth=1, steps=40, horizon=5, holdout=0.25)
    straight, _ = train_dynamics(data, cfg, progress=False, log_every=10)
    calls = {"n": 0}
    forward = DynamicsLoss.forward

    def interrupted(self, td):
        calls["n"] += 1
        if calls["n"] == 23:
            raise KeyboardInterrupt
        return forward(self, td)

    ck = tmp_path / "stage.pt"
    monkeypatch.setattr(DynamicsLoss, "forward", interrupted)
    with pytest.raises(KeyboardInterrupt):
        train_dynamics(data, cfg, progress=False, log_every=10, checkpoint=ck, save_every=5)
    monkeypatch.setattr(DynamicsLoss, "forward", forward)
    assert ck.exists()
    with pytest.raises(CheckpointError, match="another config"):
        train_dynamics(data, DynamicsConfig(hidden=16, depth=1, steps=41, horizon=5, holdout=0.25),
                       progress=False, checkpoint=ck)
    resumed, report = train_dynamics(data, cfg, progress=False, log_every=10, checkpoint=ck)
    assert report["resumed_at"] == 20 and not ck.exists()  # val steps (every 10th) call the loss too
    for (k, a), b in zip(straight.state_dict().items(), resumed.state_dict().values()):
        assert torch.equal(a, b), k


def test_defog_dynamics_under_sigterm_exits_143_and_resumes_to_the_straight_weights(tiny_dataset_root, tmp_path):
    """SIGTERM from outside (a scheduler, ``timeout``): the stage saves, says how to continue, exits
    with 143; the same command with --resume ends on the weights of a run never stopped."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from torchrl_defog.cli import main

    def args(out):
        return ["dynamics", "--dataset-root", str(tiny_dataset_root), "--out", str(out), "--steps", "5000",
                "--hidden", "16", "--depth", "1", "--batch-size", "32", "--horizon", "3", "--no-progress"]

    out, ref = tmp_path / "run", tmp_path / "ref"
    proc = subprocess.Popen([sys.executable, "-m", "torchrl_defog.cli", *args(out)], text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    stage = out / "dynamics_checkpoint.pt"
    deadline = time.monotonic() + 120
    while not stage.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)  # the first periodic save (step 2000): the stage is under way
    assert proc.poll() is None, "the stage ended before it could be stopped"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err[-3000:]
    assert f"saved {stage}; continue with the same command and --resume" in err
    assert "Traceback" not in err and not (out / "dynamics.pt").exists()
    assert main([*args(out), "--resume"]) == 0
    assert main(args(ref)) == 0
    a = DynamicsModel.from_checkpoint(out / "dynamics.pt").state_dict()
    b = DynamicsModel.from_checkpoint(ref / "dynamics.pt").state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
