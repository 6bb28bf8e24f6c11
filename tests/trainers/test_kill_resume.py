"""Crash-proof resume: ``kill -9`` a training at random points, ``--resume`` each time, and end
bit-identical (weights, optimiser, sampler, RNG, logs) to a run that was never interrupted."""
import os
import random
import signal
import subprocess
import sys
from pathlib import Path


from torchrl_defog.trainers import load_checkpoint

from ._same_state import assert_same_state

DRIVER = Path(__file__).with_name("_kill_driver.py")
TOTAL = 30  # tiny preset: 20 main + 10 finetune steps


def _args(root, out):
    return ["--preset", "tiny", "--dataset-root", str(root), "--logger", "csv", "--out", str(out),
            "--no-progress", "--checkpoint-every", "3", "--log-every", "1", "--num-threads", "1"]


def _popen(mode, value, args, resume=False):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    cmd = [sys.executable, str(DRIVER), mode, str(value), "--", *args, *(["--resume"] if resume else [])]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _logs(out: Path) -> dict:
    # steps_per_s is wall-clock timing: it differs between any two runs
    return {str(p.relative_to(out)): p.read_text() for p in sorted((out / "logs").rglob("*.csv"))
            if p.name != "steps_per_s.csv"}


def _step_of(out: Path) -> int:
    ck = out / "checkpoint.pt"
    return load_checkpoint(ck)["trainer"]["step"] if ck.exists() else 0


def test_sigkill_at_random_points_then_resume_is_bit_identical(tiny_dataset_root, tmp_path):
    ref_out, out = tmp_path / "ref", tmp_path / "killed"
    ref = _popen("none", 0, _args(tiny_dataset_root, ref_out))  # alongside the killed chain

    rng = random.Random(1234)
    kills = []
    # 1. at a random time: anywhere (a step, a log line, a checkpoint write, before the first checkpoint)
    kills.append(("time", round(rng.uniform(0.02, 0.12), 3)))
    proc = _popen(*kills[-1], _args(tiny_dataset_root, out))
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == -signal.SIGKILL, err[-2000:]
    resumed_from = [_step_of(out)]
    # 2. in the middle of writing a checkpoint (or main.pt / final.pt) of the resumed run
    kills.append(("save", f"{rng.randint(1, 2)}:{rng.uniform(0.05, 1.0):.3f}"))
    # 3. after a random optimiser step, before its logs and checkpoint
    for i, kind in enumerate(["save", "step"]):
        if kind == "step":
            s = resumed_from[-1]
            kills.append(("step", rng.randint(s + 1, min(s + 8, TOTAL - 1))))
        proc = _popen(*kills[-1], _args(tiny_dataset_root, out), resume=True)
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == -signal.SIGKILL, (kills[-1], err[-2000:])
        assert "taking over the stale lock" in err, err[-2000:]  # the killed run's lock
        resumed_from.append(_step_of(out))
    # the killed runs left their lock (and maybe a half-written temp file); the last resume ends it
    proc = _popen("none", 0, _args(tiny_dataset_root, out), resume=True)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, (kills, err[-3000:])
    _, ref_err = ref.communicate(timeout=120)
    assert ref.returncode == 0, ref_err[-3000:]

    assert resumed_from == sorted(resumed_from), (kills, resumed_from)
    for name in ("final.pt", "main.pt", "checkpoint.pt"):
        a, b = load_checkpoint(ref_out / name), load_checkpoint(out / name)
        assert a["step"] == b["step"] == (20 if name == "main.pt" else TOTAL)
        assert_same_state(a["policy_state"], b["policy_state"], f"{name} policy")
        if name == "checkpoint.pt":
            assert_same_state(a["trainer"], b["trainer"], "trainer state")  # optimiser, sampler, RNG, hooks
    ref_logs, logs = _logs(ref_out), _logs(out)
    assert len(ref_logs) >= 5 and ref_logs.keys() == logs.keys()
    for k in ref_logs:
        assert ref_logs[k] == logs[k], (k, kills)
        assert len(ref_logs[k].splitlines()) == TOTAL, k  # log_every 1: one whole line per step
    leftovers = sorted(p.name for p in out.iterdir() if p.name.startswith("."))
    assert leftovers == [], leftovers  # no lock, no temp file
