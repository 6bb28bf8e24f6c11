"""defog-hydra under SIGTERM: the run saves its checkpoint in Hydra's run directory, exits with
143, and the same command continues it to the weights of `defog train` run straight."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("hydra")

import torch  # noqa: E402

from torchrl_defog.cli import main as defog  # noqa: E402
from torchrl_defog.trainers import load_checkpoint  # noqa: E402

SLOW = Path(__file__).resolve().parents[1] / "_slow_steps.py"


def test_sigterm_in_the_freeze_trunk_stage_then_the_same_command_continues(hopper_data, tmp_path):
    root = hopper_data[0]
    args = ["preset=tiny", "method=defog", "seed=1", "optim.steps=30", "finetune.steps=30", "num_threads=1",
            "checkpoint_every=5", f"replay_buffer.dataset_root={root}", f"hydra.run.dir={tmp_path / 'run'}"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, str(SLOW), "0.03", "hydra", *args], cwd=tmp_path, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout.readline().startswith("TRAINING")
    run = tmp_path / "run"
    while not (run / "main.pt").exists():  # the main stage is done: stop the run in the freeze-trunk stage
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.005)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err[-3000:]
    assert f"interrupted: checkpoint saved in {run}; run the same command to continue" in err
    assert "Traceback" not in err and "leaked" not in err, err[-3000:]
    ck = load_checkpoint(run / "checkpoint.pt")["trainer"]
    assert ck["stage"] == "finetune" and 30 < ck["step"] < 60 and not (run / "final.pt").exists()

    again = subprocess.run([sys.executable, "-m", "torchrl_defog.hydra", *args], cwd=tmp_path, env=env, text=True,
                           capture_output=True, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    assert defog(["train", "--preset", "tiny", "--seed", "1", "--steps", "30", "--finetune-steps", "30",
                  "--checkpoint-every", "5", "--dataset-root", str(root), "--out", str(tmp_path / "cli"),
                  "--no-progress"]) == 0
    a, b = load_checkpoint(tmp_path / "cli" / "final.pt"), load_checkpoint(run / "final.pt")
    assert a["policy_state"].keys() == b["policy_state"].keys()
    assert all(torch.equal(a["policy_state"][k], b["policy_state"][k]) for k in a["policy_state"])
