"""benchmarks/results.py under SIGTERM: a grid running in a pool of workers stops cleanly (each
training saves its checkpoint, no traceback, no leaked semaphore, exit status 143), and the rerun
ends with the runs and sweeps a straight grid makes."""
import importlib.util
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import torch

from torchrl_defog.eval.sweep import DropRateSweep
from torchrl_defog.trainers import load_checkpoint

ROOT = Path(__file__).resolve().parents[1]
GRID = ["--envs", "hopper", "--levels", "medium", "--seeds", "0", "--runs", "defog", "dt",
        "--set", "hidden=16", "--set", "n_layer=1", "--set", "context_len=5", "--set", "batch_size=8",
        "--set", "steps=120", "--set", "finetune_steps=6", "--set", "warmup_steps=2", "--set", "update_interval=4",
        "--set", "checkpoint_every=10", "--set", "log_every=10", "--set", "max_drop_span=8",
        "--episodes", "2", "--max-steps", "15", "--rates", "0,0.8", "--dataset-size", "tiny"]


def _results():
    spec = importlib.util.spec_from_file_location("results_script", ROOT / "benchmarks" / "results.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_sigterm_stops_the_grid_and_the_rerun_equals_a_straight_grid(tmp_path):
    out, ref = tmp_path / "grid", tmp_path / "ref"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, str(ROOT / "benchmarks" / "results.py"), *GRID, "--out", str(out),
                             "--workers", "2"], env=env, text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    runs = out / "runs" / "hopper-medium" / "seed0"
    deadline = time.monotonic() + 240
    while not any((runs / r / "checkpoint.pt").exists() for r in ("defog", "dt")):  # a worker trains
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)  # to the parent only, as `kill PID` does
    stdout, err = proc.communicate(timeout=300)
    assert proc.returncode == 143, (stdout[-2000:], err[-3000:])
    assert f"interrupted: finished runs, checkpoints and sweeps are in {out}; run the same command to continue" in stdout
    assert "Traceback" not in err and "leaked" not in err, err[-3000:]
    stopped = [rd for rd in (runs / "defog", runs / "dt") if (rd / "checkpoint.pt").exists() and
               not (rd / "final.pt").exists()]
    assert stopped, "no training was stopped with its checkpoint"
    assert not list(out.rglob(".lock"))

    results = _results()
    assert results.main([*GRID, "--out", str(out), "--workers", "1"]) == 0
    assert results.main([*GRID, "--out", str(ref), "--workers", "1"]) == 0
    for run in ("defog", "dt"):
        a = load_checkpoint(ref / "runs" / "hopper-medium" / "seed0" / run / "final.pt")["policy_state"]
        b = load_checkpoint(runs / run / "final.pt")["policy_state"]
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), run
        for path in sorted((ref / "runs" / "hopper-medium" / "seed0" / run / "sweeps").glob("*.json")):
            assert DropRateSweep.from_json(path).summary() == \
                DropRateSweep.from_json(runs / run / "sweeps" / path.name).summary(), path.name
