"""One training per run directory: ``<out>/.lock`` refuses a second training on the same
``--out`` (also with ``--resume``) while the first runs; the lock of a killed run is taken over by
its ``--resume``; the lock goes on errors and Ctrl-C too."""
import signal

import pytest

from torchrl_defog.cli import main as defog
from tests.test_cli_safety import _dead_pid, _holder, _lock_file


def _train(root, out, *extra):
    return ["train", "--preset", "tiny", "--dataset-root", str(root), "--logger", "none", "--out", str(out),
            "--no-progress", *extra]


def test_second_training_on_the_same_out_refuses_unless_resuming_its_dead_run(tiny_dataset_root, tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    holder = _holder(out / ".lock", f"training run {out}")  # a training still running there
    try:
        for extra in ([], ["--resume"]):
            rc = defog(_train(tiny_dataset_root, out, *extra))
            err = capsys.readouterr().err.strip()
            assert rc == 2 and len(err.splitlines()) == 1, err
            assert err.startswith(f"defog train: error: training run {out} is in use by pid {holder.pid}"), err
            assert "choose another --out" in err
        assert not (out / "config.json").exists()  # nothing written into the other run's directory
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    # the holder died (kill -9): its lock is stale, and a resume of that run takes it over
    (out / "config.json").write_text("{}")  # the dead run had started (no checkpoint yet)
    assert defog(_train(tiny_dataset_root, out, "--steps", "4", "--finetune-steps", "2", "--resume")) == 0
    cap = capsys.readouterr()
    assert "taking over the stale lock" in cap.err and "starts the run from step 0" in cap.out
    assert not (out / ".lock").exists()


def test_lock_released_on_errors_and_ctrl_c(tiny_dataset_root, tmp_path, monkeypatch):
    from torchrl_defog.configs import get_preset
    from torchrl_defog.trainers.recipe import train_run
    from torchrl_defog.trainers.trainer import OfflineTrainer

    out = tmp_path / "run"
    with pytest.raises(FileNotFoundError):
        train_run(get_preset("tiny", dataset_root=str(tmp_path / "none"), logger="none"), out, progress=False)
    assert not (out / ".lock").exists()

    def interrupt(self):
        raise KeyboardInterrupt

    monkeypatch.setattr(OfflineTrainer, "next_batch", interrupt)
    res = train_run(get_preset("tiny", dataset_root=str(tiny_dataset_root), logger="none"), out, progress=False)
    assert res["interrupted"] and not (out / ".lock").exists()


def test_resume_after_a_kill_before_the_first_checkpoint(tiny_dataset_root, tmp_path):
    """A run killed before its first checkpoint left config.json, half a log line, a temp file and its lock."""
    from torchrl_defog.configs import get_preset
    from torchrl_defog.trainers import load_checkpoint
    from torchrl_defog.trainers.recipe import train_run

    cfg = dict(dataset_root=str(tiny_dataset_root), logger="csv", log_every=1, checkpoint_every=5)
    ref = train_run(get_preset("tiny", **cfg), tmp_path / "ref", progress=False)
    out = tmp_path / "run"
    (out / "logs" / "defog" / "scalars" / "train").mkdir(parents=True)
    (out / "config.json").write_text("{}")
    (out / "logs" / "defog" / "scalars" / "train" / "loss.csv").write_text("1,0.5\n2,0.4\n3,0.")
    (out / ".checkpoint.pt.x1y2z3.tmp").write_bytes(b"PK\x03\x04 half")
    _lock_file(out / ".lock", pid=_dead_pid())
    res = train_run(get_preset("tiny", **cfg), out, resume=True, progress=False)
    a, b = load_checkpoint(ref["final"]), load_checkpoint(res["final"])
    assert all(a["policy_state"][k].equal(b["policy_state"][k]) for k in a["policy_state"])
    for f in (tmp_path / "ref" / "logs").rglob("*.csv"):
        if f.name != "steps_per_s.csv":
            assert (out / f.relative_to(tmp_path / "ref")).read_text() == f.read_text(), f.name
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == []


