"""One writer at a time: lock files for run directories (``defog train --out``) and for datasets
being written (``defog collect``)."""
import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from torchrl_defog.cli import main as defog
from torchrl_defog.errors import LockedError
from torchrl_defog.lock import FileLock, dataset_lock

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}


def _holder(lock_path, what="x"):
    """A separate process that takes ``lock_path`` and sleeps (killed by the test)."""
    code = ("import sys, time\nfrom torchrl_defog.lock import FileLock\n"
            f"FileLock({str(lock_path)!r}, {what!r}).acquire()\nprint('held', flush=True)\ntime.sleep(120)\n")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=ENV)
    assert p.stdout.readline().strip() == "held"
    return p


def _dead_pid():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _lock_file(path, **info):
    path.write_text(json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "start": None, **info}))


# -- the lock itself -------------------------------------------------------------------------------
def test_lock_excludes_a_live_holder_and_takes_over_a_dead_ones(tmp_path, capsys):
    lock = tmp_path / ".lock"
    holder = _holder(lock)
    try:
        with pytest.raises(LockedError, match=rf"x is in use by pid {holder.pid} on .*\(lock file {lock}\)"):
            FileLock(lock, "x").acquire()
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    assert lock.exists()  # kill -9 leaves it behind
    with FileLock(lock, "x") as mine:
        assert f"taking over the stale lock {lock} (a lock of pid {holder.pid}" in capsys.readouterr().err
        assert json.loads(lock.read_text())["pid"] == os.getpid() and mine.took_over["pid"] == holder.pid
    assert not lock.exists()  # released


@pytest.mark.parametrize("case", ["reused_pid", "dead_pid", "old_garbage", "fresh_garbage", "other_host"])
def test_stale_or_foreign_locks(case, tmp_path, capsys):
    lock = tmp_path / ".lock"
    if case == "reused_pid":  # our pid, but a process that started at another time: not us
        _lock_file(lock, start=1)
    elif case == "dead_pid":
        _lock_file(lock, pid=_dead_pid())
    elif case in ("old_garbage", "fresh_garbage"):
        lock.write_text("{half a lo")
        if case == "old_garbage":
            os.utime(lock, (time.time() - 60, time.time() - 60))
    else:
        _lock_file(lock, host="elsewhere.example")
    if case in ("fresh_garbage", "other_host"):
        match = "being locked by another process right now" if case == "fresh_garbage" else "another host"
        with pytest.raises(LockedError, match=match):
            FileLock(lock, "x").acquire()
        assert lock.exists()
    else:
        with FileLock(lock, "x"):
            assert "taking over the stale lock" in capsys.readouterr().err


def test_many_processes_race_for_a_stale_lock_one_wins(tmp_path):
    lock = tmp_path / ".lock"
    _lock_file(lock, pid=_dead_pid())
    code = ("import sys, time\nfrom torchrl_defog.lock import FileLock\nfrom torchrl_defog.errors import LockedError\n"
            f"time.sleep(max(0.0, {time.time() + 1.5} - time.time()))\n"
            f"try:\n    FileLock({str(lock)!r}, 'x').acquire()\nexcept LockedError:\n    print('refused'); sys.exit(0)\n"
            "print('won', flush=True)\ntime.sleep(2)\n")
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, env=ENV) for _ in range(4)]
    outs = [p.communicate(timeout=60)[0].strip() for p in procs]
    assert sorted(outs) == ["refused"] * 3 + ["won"], outs


# -- two collects, one dataset id ---------------------------------------------------------------------
def _collect(root, *extra):
    return ["collect", "--env", "hopper", "--level", "medium", "--out", str(root), "--no-progress", *extra]


def test_collect_refuses_while_another_writes_the_same_id(tmp_path, capsys):
    with dataset_lock(tmp_path, "defog/hopper/medium-v0"):
        rc = defog(_collect(tmp_path, "--steps", "50"))
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert f"dataset defog/hopper/medium-v0 under {tmp_path} is in use by pid {os.getpid()}" in err
    assert "another `defog collect` is writing it" in err
    assert not (tmp_path / "defog" / "hopper" / "medium-v0").exists()


def test_two_concurrent_collects_one_wins_the_dataset_is_whole(tmp_path):
    from torchrl_defog.data.minari import dataset_info, load_dataset

    steps = 12_000
    cmd = [sys.executable, "-m", "torchrl_defog.cli", *_collect(tmp_path, "--steps", str(steps))]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
             for _ in range(2)]
    res = [(p.wait(timeout=300), *p.communicate()) for p in procs]
    assert sorted(r[0] for r in res) == [0, 2], res
    loser_err = next(r[2] for r in res if r[0] == 2).strip()
    assert len(loser_err.splitlines()) == 1 and loser_err.startswith("defog collect: error:"), loser_err
    # the loser met the winner's lock written (its pid), or still being written (created, not yet
    # filled: the winner is between O_EXCL and its write), or the finished dataset
    assert ("is in use by pid" in loser_err or "is being locked by another process right now" in loser_err
            or "already exists" in loser_err or "while this one was being written" in loser_err), loser_err
    td = load_dataset(tmp_path / "defog" / "hopper" / "medium-v0")
    info = dataset_info(tmp_path / "defog" / "hopper" / "medium-v0")
    assert td.numel() == steps == info.total_steps and int(td["episode"].max()) + 1 == info.total_episodes
    leftovers = [p.name for p in tmp_path.rglob(".*")]
    assert leftovers == [], leftovers  # no staging directory, no lock


def test_a_dataset_that_appears_during_the_write_is_kept(tmp_path, monkeypatch):
    """A writer that did not take the lock (another root path, an old version) finished first."""
    import minari

    from torchrl_defog.data.minari import load_dataset
    from torchrl_defog.datasets import generate_dataset

    other = generate_dataset("hopper", "random", steps=60, out=tmp_path / "other")
    final = tmp_path / "root" / "defog" / "hopper" / "random-v0"
    real = minari.create_dataset_from_buffers

    def and_meanwhile(*a, **kw):
        ds = real(*a, **kw)
        import shutil

        shutil.copytree(other, final)  # the other writer's rename lands now
        return ds

    monkeypatch.setattr(minari, "create_dataset_from_buffers", and_meanwhile)
    with pytest.raises(FileExistsError, match=r"a dataset appeared at .* while this one was being written"):
        generate_dataset("hopper", "random", steps=80, out=tmp_path / "root")
    assert load_dataset(final).numel() == 60  # the other one, whole
    assert [p.name for p in (tmp_path / "root").rglob(".*")] == []


def test_the_input_errors_survive_pickling():
    """A worker process's error reaches the parent as itself (a class whose ``__init__`` takes
    two arguments would break the pool instead, hiding the message)."""
    import pickle

    from torchrl_defog import errors

    for cls in (errors.InputError, errors.CheckpointError, errors.UnsafeCheckpointError,
                errors.CheckpointWriteError, errors.DatasetError):
        err = pickle.loads(pickle.dumps(cls("/runs/a/checkpoint.pt", "was saved with\n another config")))
        assert type(err) is cls and str(err) == "/runs/a/checkpoint.pt: was saved with another config"
        assert err.path == "/runs/a/checkpoint.pt" and err.problem == "was saved with another config"
        assert str(pickle.loads(pickle.dumps(cls(None, "bad")))) == "bad"
    lock = pickle.loads(pickle.dumps(LockedError("held by pid 1")))
    assert type(lock) is LockedError and str(lock) == "held by pid 1"
