"""A 2x2 tiny grid (defog, dt x seeds 0, 1) as a Hydra multirun on submitit_local, two jobs at once:
the second job is killed (SIGKILL) mid-training, which fails the multirun after its first batch;
the same command finishes the grid (the finished job is skipped, the killed one resumes, the
second batch runs), and the report equals, table for table, the report of the same grid trained
by `defog train` and swept by `defog eval`; every final.pt is bit-identical (the resumed one too)."""
import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("hydra")
pytest.importorskip("hydra_plugins.hydra_submitit_launcher")

import torch  # noqa: E402

from torchrl_defog.cli import main as defog  # noqa: E402

from .test_entry_point import same_payload  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
STEPS, CKPT = 48, 4  # a wide window between the first checkpoint and the end, for the kill


def _results():
    spec = importlib.util.spec_from_file_location("results_script_hydra", ROOT / "benchmarks" / "results.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _kill_after_first_checkpoint(run_glob, proc, timeout=300.0):
    """SIGKILL the process training the run (its pid is in the run lock) as soon as its first
    checkpoint is there (``checkpoint.pt`` appears by one rename, so it is whole); returns the
    run directory. The run keeps ``STEPS - CKPT`` steps between that and its end. No SIGSTOP /
    SIGCONT: submitit's job process logs every SIGCONT from a signal handler, and a stream of
    them breaks its logging mid-write (a reentrant flush) and ends the job."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        for lock in run_glob():
            try:
                pid = json.loads(lock.read_text())["pid"]
            except (OSError, ValueError, KeyError):
                continue  # being written
            rd = lock.parent
            while time.monotonic() < deadline:
                if (rd / "checkpoint.pt").exists():
                    try:
                        os.kill(pid, signal.SIGKILL)
                        return rd
                    except ProcessLookupError:
                        break
                if proc.poll() is not None or not lock.exists():
                    break
                time.sleep(0.002)
            proc.kill()
            files = sorted(str(f.relative_to(rd)) for f in rd.rglob("*"))
            runlog = (rd / "defog.log").read_text() if (rd / "defog.log").exists() else ""
            errs = {str(f.relative_to(rd.parents[3])): f.read_text()[-1500:]
                    for f in rd.parents[3].glob(".submitit/*/*_log.err")}  # the jobs' own stderr
            raise AssertionError(f"the run's process {pid} ended before it could be killed; run dir: {files}; "
                                 f"defog.log: {runlog[-2000:]}; job stderr: {errs}; "
                                 f"log: {proc.communicate()[0][-3000:]}")
        time.sleep(0.02)
    raise AssertionError("the run to kill never started")


@pytest.mark.slow
def test_grid_killed_then_finished_by_rerun_and_reported(hopper_data, tmp_path):
    root = hopper_data[0]
    grid = tmp_path / "grid"
    cmd = [sys.executable, "-m", "torchrl_defog.hydra", "-m", "preset=tiny", "method=defog,dt", "seed=0,1",
           f"optim.steps={STEPS}", f"checkpoint_every={CKPT}", "finetune.steps=4", "num_threads=1",
           f"replay_buffer.dataset_root={root}", "drop_sweep.enabled=true", "drop_sweep.episodes=2",
           "drop_sweep.max_steps=15", "hydra/launcher=submitit_local", "hydra.sweeper.max_batch_size=2",
           f"hydra.sweep.dir={grid}"]
    first = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        killed = _kill_after_first_checkpoint(lambda: grid.glob("tiny/defog/seed1/*/.lock"), first)  # job 1 of 4
        log = first.communicate(timeout=300)[0]
    finally:
        first.kill()
    assert first.returncode != 0 and "has not produced any output" in log, log[-3000:]
    assert (killed / "checkpoint.pt").exists() and not (killed / "final.pt").exists()
    assert not (grid / "tiny" / "dt").exists()  # the second batch never started
    done = {p: p.stat().st_mtime_ns for p in grid.glob("tiny/*/seed*/*/final.pt")}
    assert len(done) == 1

    second = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=400)
    assert second.returncode == 0, (second.stdout + second.stderr)[-3000:]
    for path, mtime in done.items():  # finished: skipped, sweeps kept
        assert path.stat().st_mtime_ns == mtime and ": skipped" in (path.parent / "defog.log").read_text()
    assert ": resumed" in (killed / "defog.log").read_text()
    runs = {(p.parts[-4], int(p.parts[-3][4:])): p.parent for p in grid.glob("tiny/*/seed*/*/config.json")}
    assert sorted(runs) == [("defog", 0), ("defog", 1), ("dt", 0), ("dt", 1)]

    # the same grid through `defog train` + `defog eval`
    cli = tmp_path / "cli"
    for (method, seed), rd in runs.items():
        out = cli / f"{method}-{seed}"
        extra = ["--finetune-steps", "4"] if method == "defog" else []  # dt does not read it: the grid reset it
        assert defog(["train", "--preset", "tiny", "--method", method, "--seed", str(seed), "--steps", str(STEPS),
                      "--checkpoint-every", str(CKPT), "--num-threads", "1", "--dataset-root", str(root),
                      "--out", str(out), "--no-progress", *extra]) == 0
        agents = [f"DeFog={out / 'final.pt'}", f"DeFog (main)={out / 'main.pt'}"] if method == "defog" else \
            [f"DT={out / 'final.pt'}"]
        assert defog(["eval", *agents, "--out", str(out / "sweeps"), "--seed", str(1000 + seed), "--episodes", "2",
                      "--max-steps", "15", "--no-progress"]) == 0
        assert (rd / "config.json").read_text() == (out / "config.json").read_text()
        same_payload(torch.load(rd / "final.pt", weights_only=True), torch.load(out / "final.pt", weights_only=True))

    results = _results()
    assert results.main(["--from", str(grid), "--out", str(tmp_path / "rep_hydra")]) == 0
    assert results.main(["--from", str(cli), "--out", str(tmp_path / "rep_cli")]) == 0
    a, b = (tmp_path / "rep_hydra" / "RESULTS.md").read_text(), (tmp_path / "rep_cli" / "RESULTS.md").read_text()
    def tables(text):  # claims and tables; the cost table (times) is only in the Hydra tree's report
        return text.split("## The paper's claims", 1)[1].split("## Cost per run", 1)[0].rstrip()

    assert "| DeFog (main) |" in a and "| DT |" in a and "## Cost per run" in a
    assert tables(a) == tables(b)
    assert json.loads((tmp_path / "rep_hydra" / "summary.json").read_text()) == \
        json.loads((tmp_path / "rep_cli" / "summary.json").read_text())
