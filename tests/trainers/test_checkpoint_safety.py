"""Checkpoints without pickle: no code runs when loading, clear one-line errors for corrupted or
foreign files, conversion of old files only with --trust, and full-disk writes that lose nothing."""
import errno
import io
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from torchrl_defog.cli import main as defog
from torchrl_defog.configs import get_preset
from torchrl_defog.errors import CheckpointError, CheckpointWriteError, UnsafeCheckpointError
from torchrl_defog.trainers import checkpoint as ckmod
from torchrl_defog.trainers import load_checkpoint, save_checkpoint
from torchrl_defog.trainers.recipe import load_agent, train_run


def _cfg(root, **kw):
    return get_preset("tiny", **{"dataset_root": str(root), "logger": "csv", "log_every": 1, "checkpoint_every": 3, **kw})


@pytest.fixture(scope="module")
def run(tiny_dataset_root, tmp_path_factory):
    """One finished tiny DeFog run (the reference for resumed runs)."""
    out = tmp_path_factory.mktemp("ref") / "run"
    train_run(_cfg(tiny_dataset_root), out, progress=False)
    return out


class _Evil:
    """Pickles as a call to ``exec``: unpickling it unrestricted creates ``marker``."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('code ran')",))


def _write_evil(path, marker, base=None):
    payload = dict(base or {})
    payload.update(checkpoint_version=2, config=_Evil(marker))
    torch.save(payload, path)
    return path


def _one_line_error(capsys, rc, *needles):
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, (n, err)
    return err


# -- 1. no code in checkpoints ---------------------------------------------------------------------
def test_every_file_a_run_writes_loads_with_weights_only(run, tiny_dataset_root, tmp_path):
    td3 = train_run(_cfg(tiny_dataset_root, method="td3bc", steps=4, td3bc_hidden=16, td3bc_batch_size=16,
                         logger="none"), tmp_path / "td3bc", progress=False)
    for f in [run / "checkpoint.pt", run / "main.pt", run / "final.pt", td3["checkpoint"], td3["final"]]:
        payload = torch.load(f, weights_only=True)  # torch's own safe loader accepts it
        assert payload["checkpoint_version"] == ckmod.CHECKPOINT_VERSION
        assert isinstance(payload["config"], dict)
        ckmod.check_plain(payload)


@pytest.mark.parametrize("bad", [np.zeros(3), np.float64(1.0), np.int64(3), object(), Path("x"), {1, 2}])
def test_save_refuses_what_a_safe_load_would_refuse(tmp_path, bad):
    with pytest.raises(TypeError, match=r"payload\['stats'\]\['obs_mean'\] is a .*only tensors and plain"):
        save_checkpoint(tmp_path / "c.pt", {"stats": {"obs_mean": bad}})
    assert not (tmp_path / "c.pt").exists() and os.listdir(tmp_path) == []


def test_a_checkpoint_that_would_run_code_is_refused_by_every_loading_path(run, tiny_dataset_root, tmp_path, capsys):
    marker = tmp_path / "PWNED"
    # a real run directory whose checkpoint.pt was swapped for the malicious file
    out = tmp_path / "victim"
    shutil.copytree(run, out)
    base = load_checkpoint(run / "final.pt")
    evil = _write_evil(tmp_path / "policy.pt", marker, base)
    shutil.copy(evil, out / "checkpoint.pt")

    with pytest.raises(UnsafeCheckpointError, match=r"policy\.pt: refused: .*\(exec\).*run as code"):
        load_checkpoint(evil)
    with pytest.raises(UnsafeCheckpointError, match="refused"):
        load_agent(evil)
    rc = defog(["eval", str(evil), "--episodes", "1", "--drop-rates", "0", "--out", str(tmp_path / "ev"),
                "--no-progress"])
    _one_line_error(capsys, rc, "defog eval: error:", str(evil), "refused")
    rc = defog(["render", str(evil), "--out", str(tmp_path / "r.gif"), "--steps", "3"])
    _one_line_error(capsys, rc, "defog render: error:", str(evil), "refused")
    rc = defog(["train", "--preset", "tiny", "--dataset-root", str(tiny_dataset_root), "--logger", "none",
                "--out", str(out), "--resume", "--no-progress"])
    _one_line_error(capsys, rc, "defog train: error:", str(out / "checkpoint.pt"), "refused")
    rc = defog(["convert", str(evil), str(tmp_path / "new.pt")])
    _one_line_error(capsys, rc, "defog convert: error:", "--trust")
    assert not (tmp_path / "new.pt").exists()
    # the installed command line, as a user runs it: one line on stderr, no traceback
    proc = subprocess.run([sys.executable, "-m", "torchrl_defog.cli", "eval", str(evil), "--no-progress",
                           "--out", str(tmp_path / "ev2")], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONWARNINGS": "ignore"})
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith(f"defog eval: error: {evil}: refused")
    assert not marker.exists(), "loading ran the code the checkpoint carries"
    assert not (out / "final.pt").read_bytes() != (run / "final.pt").read_bytes()  # the run was not touched

    # the file is a live exploit: an unrestricted unpickle does run it
    live = tmp_path / "LIVE"
    torch.load(_write_evil(tmp_path / "twin.pt", live), weights_only=False)
    assert live.read_text() == "code ran"


def _old_style(path, src):
    """A checkpoint as an older release could write it: numpy arrays and scalars, format 1."""
    ck = load_checkpoint(src)
    ck["checkpoint_version"] = 1
    ck["stats"] = {k: (np.asarray(v, np.float32) if isinstance(v, list) else v) for k, v in ck["stats"].items()}
    ck["step"] = np.int64(ck["step"])
    torch.save(ck, path)
    return path


def test_old_checkpoints_are_refused_with_how_to_convert_them(run, tmp_path, capsys):
    old = _old_style(tmp_path / "old.pt", run / "final.pt")
    with pytest.raises(UnsafeCheckpointError, match=r"numpy.*defog convert .*old\.pt NEW\.pt --trust"):
        load_agent(old)
    rc = defog(["eval", str(old), "--no-progress", "--out", str(tmp_path / "ev")])
    _one_line_error(capsys, rc, "defog convert", "--trust")
    new = tmp_path / "new.pt"
    assert defog(["convert", str(old), str(new)]) == 2 and not new.exists()  # not without --trust
    capsys.readouterr()
    assert defog(["convert", str(old), str(new), "--trust"]) == 0
    assert "format 1, unpickled with --trust" in capsys.readouterr().out
    a, b = load_agent(run / "final.pt"), load_agent(new)
    assert b.step == a.step and b.stats == a.stats
    sa, sb = a.policy.state_dict(), b.policy.state_dict()
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
    assert torch.load(new, weights_only=True)["checkpoint_version"] == ckmod.CHECKPOINT_VERSION
    # a format-1 file that holds only tensors and plain data still loads as it is
    v1 = load_checkpoint(run / "final.pt")
    v1["checkpoint_version"] = 1
    torch.save(v1, tmp_path / "v1.pt")
    assert load_agent(tmp_path / "v1.pt").step == a.step


# -- 2. corrupted or foreign files -------------------------------------------------------------------
def _make_bad(kind, run, d: Path) -> Path:
    final = (run / "final.pt").read_bytes()
    p = d / f"{kind}.pt"
    if kind == "truncated":
        p.write_bytes(final[: len(final) // 2])
    elif kind == "truncated_tiny":
        p.write_bytes(final[:100])
    elif kind == "empty":
        p.write_bytes(b"")
    elif kind == "text":
        shutil.copy(run / "config.json", p)
    elif kind == "random_bytes":
        p.write_bytes(np.random.default_rng(0).bytes(4096))
    elif kind == "plain_zip":
        with zipfile.ZipFile(p, "w") as z:
            z.writestr("notes.txt", "hello")
    elif kind == "tensor":
        torch.save(torch.zeros(3), p)
    elif kind == "state_dict":
        torch.save(load_checkpoint(run / "final.pt")["policy_state"], p)
    elif kind == "newer":
        ck = load_checkpoint(run / "final.pt")
        ck["checkpoint_version"] = ckmod.CHECKPOINT_VERSION + 1
        torch.save(ck, p)
    elif kind == "bad_version":
        ck = load_checkpoint(run / "final.pt")
        ck["checkpoint_version"] = "two"
        torch.save(ck, p)
    elif kind == "directory":
        p.mkdir()
    elif kind == "no_policy":
        save_checkpoint(p, {"config": {}, "step": 3})
    elif kind == "wrong_weights":
        ck = load_checkpoint(run / "final.pt")
        ck["model_kwargs"]["config"]["n_embd"] = 32  # the weights are for a width of 16
        save_checkpoint(p, ck)
    elif kind == "flipped_bytes":
        b = bytearray(final)
        z = zipfile.ZipFile(io.BytesIO(final))
        info = next(i for i in z.infolist() if i.filename.endswith("data.pkl"))
        start = info.header_offset + 30 + len(info.filename) + len(info.extra)
        b[start:start + 64] = b"\xff" * 64  # the pickle stream overwritten
        p.write_bytes(bytes(b))
    return p


BAD_FILES = {
    "truncated": r"is truncated or corrupted: a PyTorch zip archive without a readable directory at its end \(\d+ bytes",
    "truncated_tiny": r"is truncated or corrupted: .* \(100 bytes",
    "empty": r"is empty \(0 bytes\), not a checkpoint",
    "text": r"is not a checkpoint: neither a PyTorch zip archive nor a legacy PyTorch file",
    "random_bytes": r"is not a checkpoint: neither a PyTorch zip archive",
    "plain_zip": r"is a zip archive but not a PyTorch checkpoint \(no data\.pkl",
    "tensor": r"holds a Tensor, not a torchrl_defog checkpoint",
    "state_dict": r"is a PyTorch file but not a torchrl_defog checkpoint \(no 'checkpoint_version'",
    "newer": r"has checkpoint format version 3, newer than this torchrl_defog reads \(up to 2\): upgrade",
    "bad_version": r"has an invalid checkpoint_version 'two'",
    "directory": r"is a directory, not a checkpoint file",
    "no_policy": r"holds no policy",
    "wrong_weights": r"does not describe a policy this torchrl_defog builds \(RuntimeError: .*size mismatch",
    "flipped_bytes": r"is corrupted",
}


@pytest.mark.parametrize("kind", sorted(BAD_FILES))
def test_corrupted_or_foreign_file_gives_one_line_naming_it(kind, run, tmp_path, capsys):
    bad = _make_bad(kind, run, tmp_path)
    with pytest.raises(CheckpointError, match=BAD_FILES[kind]) as info:
        load_agent(bad)
    msg = str(info.value)
    assert msg.startswith(f"{bad}: ") and "\n" not in msg, msg
    rc = defog(["eval", str(bad), "--no-progress", "--out", str(tmp_path / "ev")])
    _one_line_error(capsys, rc, f"defog eval: error: {bad}: ")


def test_missing_checkpoint(tmp_path, capsys):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_agent(tmp_path / "nope.pt")
    rc = defog(["eval", str(tmp_path / "nope.pt"), "--no-progress", "--out", str(tmp_path / "ev")])
    _one_line_error(capsys, rc, "nope.pt", "does not exist")


def test_resume_refuses_another_runs_or_a_policy_only_checkpoint(run, tiny_dataset_root, tmp_path):
    out = tmp_path / "other"
    shutil.copytree(run, out)
    with pytest.raises(CheckpointError, match=r"belongs to another run \(seed 0 in the checkpoint, 1 requested\)"):
        train_run(_cfg(tiny_dataset_root, seed=1), out, resume=True, progress=False)
    shutil.copy(run / "final.pt", out / "checkpoint.pt")
    with pytest.raises(CheckpointError, match=r"checkpoint\.pt: is a checkpoint without 'trainer'"):
        train_run(_cfg(tiny_dataset_root), out, resume=True, progress=False)
    assert not (out / ".lock").exists()


# -- 4. disk full ----------------------------------------------------------------------------------------
class _FullDisk(io.FileIO):
    """A temp file on a disk that fills up after ``room`` bytes: the write that crosses it writes
    what fits and raises ``ENOSPC`` (as ``write(2)`` does)."""

    room = 0

    def write(self, data):
        n = len(data)
        if n > type(self).room:
            if type(self).room:
                super().write(bytes(data)[: type(self).room])
            type(self).room = 0
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        type(self).room -= n
        return super().write(data)


def _fill_disk_on_write(monkeypatch, nth: int, room: int = 2000):
    """The ``nth`` atomic write from now (config.json, checkpoints, ...) runs out of space."""
    calls = [0]

    def fdopen(fd, mode):
        calls[0] += 1
        if calls[0] == nth:
            _FullDisk.room = room
            return _FullDisk(fd, "wb")
        return os.fdopen(fd, mode)

    monkeypatch.setattr(ckmod, "_fdopen", fdopen)


def test_full_disk_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    p = tmp_path / "c.pt"
    save_checkpoint(p, {"w": torch.arange(10_000.0), "step": 1})
    _fill_disk_on_write(monkeypatch, 1)
    with pytest.raises(CheckpointWriteError) as info:
        save_checkpoint(p, {"w": torch.zeros(10_000), "step": 2})
    assert str(info.value) == (f"{p}: cannot write the checkpoint ([Errno 28] No space left on device); "
                               "the previous file there is unchanged")
    assert isinstance(info.value.__cause__, OSError) and info.value.__cause__.errno == errno.ENOSPC
    ck = load_checkpoint(p)
    assert ck["step"] == 1 and torch.equal(ck["w"], torch.arange(10_000.0))
    assert sorted(os.listdir(tmp_path)) == ["c.pt"]  # the temp file is gone


def test_full_disk_during_training_reports_keeps_checkpoint_and_logs_then_resumes(
        run, tiny_dataset_root, tmp_path, monkeypatch, capsys):
    out = tmp_path / "full"
    # writes: config.json, then checkpoints at steps 3, 6, 9: the one at step 9 fails
    _fill_disk_on_write(monkeypatch, 4)
    rc = defog(["train", "--preset", "tiny", "--dataset-root", str(tiny_dataset_root), "--logger", "csv",
                "--log-every", "1", "--checkpoint-every", "3", "--out", str(out), "--no-progress"])
    _one_line_error(capsys, rc, f"defog train: error: {out / 'checkpoint.pt'}: cannot write the checkpoint "
                                "([Errno 28] No space left on device); the previous file there is unchanged")
    assert load_checkpoint(out / "checkpoint.pt")["trainer"]["step"] == 6  # still loadable
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint.pt", "config.json", "logs"]  # no temp, no lock
    loss = next((out / "logs").rglob("loss.csv")).read_text().splitlines()
    assert [int(line.split(",")[0]) for line in loss] == list(range(1, 10))  # logged up to the failure
    monkeypatch.undo()
    done = train_run(_cfg(tiny_dataset_root), out, resume=True, progress=False)
    a, b = load_checkpoint(run / "final.pt"), load_checkpoint(done["final"])
    assert all(torch.equal(a["policy_state"][k], b["policy_state"][k]) for k in a["policy_state"])
    for f in (run / "logs").rglob("*.csv"):
        if f.name != "steps_per_s.csv":
            assert (out / f.relative_to(run)).read_text() == f.read_text(), f.name
