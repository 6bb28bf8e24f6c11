"""SIGTERM from outside, as a scheduler, ``timeout`` or a container stop sends it: the command
saves, says how to continue, exits with 143, and leaves no worker process or semaphore behind."""
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import torch

from torchrl_defog.cli import main as defog
from torchrl_defog.trainers import OfflineTrainer, load_checkpoint, recipe

SLOW = Path(__file__).with_name("_slow_steps.py")
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def _tiny(root, out, *extra):
    return ["train", "--preset", "tiny", "--dataset-root", str(root), "--out", str(out), "--no-progress",
            "--logger", "csv", "--log-every", "1", "--checkpoint-every", "4", *extra]


def _clean(err: str) -> None:
    assert "Traceback" not in err, err[-3000:]
    assert "leaked" not in err, err[-3000:]  # multiprocessing's resource tracker: semaphores left behind


def _state_equal(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_defog_train_sigterm_at_a_random_moment_saves_and_resumes_exactly(tiny_dataset_root, tmp_path):
    out, ref = tmp_path / "run", tmp_path / "ref"
    args = _tiny(tiny_dataset_root, out, "--steps", "40", "--finetune-steps", "20")
    proc = subprocess.Popen([sys.executable, str(SLOW), "0.02", "defog", *args], env=ENV, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout.readline().startswith("TRAINING")
    time.sleep(random.Random(0).uniform(0.05, 0.6))  # somewhere in the 60 steps (25 ms each)
    proc.send_signal(signal.SIGTERM)
    stdout, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err[-3000:]
    assert f"interrupted: checkpoint saved to {out / 'checkpoint.pt'} (continue with --resume)" in stdout
    _clean(err)
    step = load_checkpoint(out / "checkpoint.pt")["trainer"]["step"]
    assert 0 < step < 60 and not (out / "final.pt").exists()

    assert defog([*args, "--resume"]) == 0
    assert defog(_tiny(tiny_dataset_root, ref, "--steps", "40", "--finetune-steps", "20")) == 0
    for name in ("final.pt", "main.pt"):
        assert _state_equal(load_checkpoint(ref / name)["policy_state"], load_checkpoint(out / name)["policy_state"])


def _env_workers(pid: int) -> list:
    """The children of ``pid`` running its command line: its env workers (not the resource tracker
    or a library's probe subprocess, once that has started)."""
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    kids = []
    for child in text.split():
        try:
            cmdline = Path(f"/proc/{child}/cmdline").read_bytes()
        except OSError:
            continue
        if b"torchrl_defog.cli" in cmdline:
            kids.append(int(child))
    return kids


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[-1].split()[0]
    except OSError:
        return True
    return state in ("Z", "X")  # a zombie waits for init to reap it: it runs nothing


def test_defog_eval_sigterm_mid_sweep_stops_its_env_workers(tiny_dataset_root, tmp_path):
    assert defog(_tiny(tiny_dataset_root, tmp_path / "run")) == 0
    cmd = [sys.executable, "-m", "torchrl_defog.cli", "eval", f"DeFog={tmp_path / 'run' / 'final.pt'}",
           "--workers", "2", "--episodes", "40", "--drop-rates", "0,0.3,0.6,0.9", "--no-progress",
           "--out", str(tmp_path / "eval")]
    proc = subprocess.Popen(cmd, env=ENV, text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    workers = []
    for _ in range(3000):  # the sweep has started when its env workers are there (still there 0.2 s
        workers = _env_workers(proc.pid)  # later: a subprocess being started is a fork for a moment)
        if workers:
            time.sleep(0.2)
            workers = [w for w in workers if w in _env_workers(proc.pid)]
        if workers or proc.poll() is not None:
            break
        time.sleep(0.01)
    assert workers, "no env worker started"
    proc.send_signal(signal.SIGTERM)
    stdout, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, (stdout[-2000:], err[-3000:])
    assert "interrupted: 0 checkpoint(s) evaluated" in stdout and "rerun the same command" in stdout
    _clean(err)
    deadline = time.monotonic() + 10
    while not all(_gone(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert all(_gone(w) for w in workers), workers


def test_quickstart_sigterm_in_dt_training_then_the_rerun_resumes_it(tmp_path, monkeypatch, capsys):
    from torchrl_defog.configs import get_preset
    from torchrl_defog.trainers.algorithms import for_method

    out = tmp_path / "qs"
    args = ["quickstart", "--out", str(out), "--preset", "tiny", "--data-steps", "1500", "--episodes", "1",
            "--drop-rates", "0,0.8", "--max-steps", "20", "--no-progress", "--jobs", "1"]
    made = []

    class SignalInDT(OfflineTrainer):  # the second training of the quickstart is DT's
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            made.append(self)
            self.register_op("post_loss", self._signal)

        def _signal(self, tr, loss_td):
            if len(made) == 2 and tr.step == 5:
                os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(recipe, "OfflineTrainer", SignalInDT)
    assert defog(args) == 143
    log = capsys.readouterr().out
    assert f"interrupted: rerun the same command to resume from {out / 'dt' / 'checkpoint.pt'}" in log
    assert (out / "defog" / "final.pt").exists() and not (out / "dt" / "final.pt").exists()
    assert load_checkpoint(out / "dt" / "checkpoint.pt")["trainer"]["step"] == 6

    monkeypatch.setattr(recipe, "OfflineTrainer", OfflineTrainer)
    assert defog(args) == 0
    log = capsys.readouterr().out
    assert "reusing trained defog" in log and "training dt (20 main steps) (resuming)" in log
    assert "return (normalised score) per test drop rate" in log
    cfg, _ = for_method(get_preset("tiny", seed=0, dataset_root=str(out / "data")), "dt")
    straight = recipe.train_run(cfg, tmp_path / "dt_ref", progress=False)
    assert _state_equal(load_checkpoint(straight["final"])["policy_state"],
                        load_checkpoint(out / "dt" / "final.pt")["policy_state"])


def test_quickstart_sigterm_with_the_trainings_side_by_side_saves_both_and_the_rerun_resumes(tmp_path):
    """``--jobs 2`` (the default): SIGTERM to the command reaches both training processes, each
    saves its checkpoint, the command exits with 143 and names both; the rerun resumes them."""
    from torchrl_defog.configs import get_preset
    from torchrl_defog.trainers.algorithms import for_method

    out = tmp_path / "qs"
    args = ["quickstart", "--out", str(out), "--preset", "tiny", "--data-steps", "1500", "--steps", "1500",
            "--finetune-steps", "10", "--episodes", "1", "--drop-rates", "0,0.8", "--max-steps", "20",
            "--no-progress"]
    proc = subprocess.Popen([sys.executable, "-m", "torchrl_defog.cli", *args], env=ENV, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    checkpoints = [out / "defog" / "checkpoint.pt", out / "dt" / "checkpoint.pt"]
    deadline = time.monotonic() + 180
    while not all(c.exists() for c in checkpoints) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)  # both trainings under way (the tiny preset saves every 10 steps)
    assert proc.poll() is None, "the trainings ended before they could be stopped"
    proc.send_signal(signal.SIGTERM)
    stdout, err = proc.communicate(timeout=180)
    assert proc.returncode == 143, err[-3000:]
    assert "trainings side by side" in stdout
    assert (f"interrupted: rerun the same command to resume from {checkpoints[0]}, {checkpoints[1]}" in stdout
            or f"interrupted: rerun the same command to resume from {checkpoints[1]}, {checkpoints[0]}" in stdout), stdout
    _clean(err)
    assert not (out / "dt" / "final.pt").exists()
    assert 0 < load_checkpoint(checkpoints[1])["trainer"]["step"] < 1500

    assert defog(args) == 0  # the rerun: both resumed side by side, then the sweep
    cfg, _ = for_method(get_preset("tiny", seed=0, steps=1500, dataset_root=str(out / "data")), "dt")
    straight = recipe.train_run(cfg, tmp_path / "dt_ref", progress=False)
    assert _state_equal(load_checkpoint(straight["final"])["policy_state"],
                        load_checkpoint(out / "dt" / "final.pt")["policy_state"])


def test_quickstart_sigterm_before_defog_on_predicted_fills_started_then_the_rerun_trains_it(tmp_path, capsys):
    """``--fills predicted``: SIGTERM while the dynamics model and DT train side by side saves both;
    DeFog, which waits for the model, never starts. A rerun with another model step count is
    refused in one line naming the checkpoint (the other training saves and stops: no wait for
    it); the same command resumes the two, then trains DeFog."""
    out = tmp_path / "qs"
    args = ["quickstart", "--out", str(out), "--preset", "tiny", "--data-steps", "1500", "--steps", "1500",
            "--finetune-steps", "10", "--episodes", "1", "--drop-rates", "0,0.8", "--max-steps", "20",
            "--no-progress", "--fills", "predicted", "--predictor-steps", "6000"]
    proc = subprocess.Popen([sys.executable, "-m", "torchrl_defog.cli", *args], env=ENV, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    checkpoints = [out / "dt" / "checkpoint.pt", out / "dynamics" / "dynamics_checkpoint.pt"]
    deadline = time.monotonic() + 180
    while not all(c.exists() for c in checkpoints) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)  # both under way (the model saves every 500 steps)
    assert proc.poll() is None and not (out / "dynamics" / "dynamics.pt").exists()
    proc.send_signal(signal.SIGTERM)
    stdout, err = proc.communicate(timeout=180)
    assert proc.returncode == 143, err[-3000:]
    _clean(err)
    assert "interrupted: rerun the same command" in stdout
    assert not (out / "defog_predicted").exists(), "DeFog started before its dynamics model was saved"
    assert not (out / "dt" / "final.pt").exists() and not (out / "dynamics" / "dynamics.pt").exists()
    dt_step = load_checkpoint(checkpoints[0])["trainer"]["step"]

    t0 = time.monotonic()
    assert defog([a if a != "6000" else "7000" for a in args]) == 2
    msg = capsys.readouterr().err
    assert "dynamics_checkpoint.pt" in msg and "another config" in msg and "steps" in msg, msg
    assert time.monotonic() - t0 < 60, "the error waited for the other training to finish"
    assert not (out / "dt" / "final.pt").exists() and load_checkpoint(checkpoints[0])["trainer"]["step"] >= dt_step

    assert defog(args) == 0
    assert (out / "dynamics" / "dynamics.pt").exists() and (out / "defog_predicted" / "final.pt").exists()
    assert (out / "eval" / "DeFog, predicted fills.json").exists()
