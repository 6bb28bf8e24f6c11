"""Lock files: one writer per run directory (``defog train --out``) and per dataset being written
(``defog collect``).

A lock is a small JSON file (pid, host, process start time, a random token) created with
``O_CREAT | O_EXCL``, so that of two processes exactly one creates it. It is removed when the
holder ends, also on Ctrl-C and exceptions. A lock whose process no longer runs (killed with
``kill -9``, a crash, a reboot) is stale: the next taker removes it and says so on stderr. A lock
of a live process, or of another host (whose processes cannot be checked), is refused with
:class:`~torchrl_defog.errors.LockedError`. Taking over a stale lock is serialised with
``flock`` on the lock's directory, so two takers cannot both win.

Torch-free.
"""
from __future__ import annotations

import contextlib
import functools
import inspect
import json
import os
import secrets
import socket
import sys
import time
from pathlib import Path
from typing import Optional

from .errors import LockedError

__all__ = ["FileLock", "locked_run", "dataset_lock"]

_FRESH_S = 10.0  # an unreadable lock younger than this is being written by its creator


def _proc_stat(pid: int):
    """``(state, start_ticks)`` of ``pid`` from ``/proc`` (Linux), or ``None`` when unknown."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return ("gone", None) if Path("/proc/self/stat").exists() else None
    except OSError:
        return None
    fields = text.rsplit(")", 1)[-1].split()
    try:
        return fields[0], int(fields[19])
    except (IndexError, ValueError):
        return None


def _alive(pid: int, start) -> bool:
    """Whether ``pid`` (started at ``start`` ticks, when known) still runs on this host."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # someone else's process: it exists
    except OSError:
        return True
    stat = _proc_stat(pid)
    if stat is None:
        return True
    state, ticks = stat
    if state in ("gone", "Z", "X"):
        return False  # exited (a zombie waits for its parent to reap it)
    if start is not None and ticks is not None and int(start) != ticks:
        return False  # the pid was reused by another process
    return True


@contextlib.contextmanager
def _guard(directory: Path):
    """Serialise stale-lock takeovers in ``directory`` (``flock`` on it; a no-op without fcntl)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not on Linux
        yield
        return
    fd = os.open(directory, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the flock


class FileLock:
    """An exclusive lock file at ``path`` (see the module docstring).

    Args:
        path: the lock file (its directory must exist).
        what: what it protects, for messages ("training run runs/x").
        hint: what to do instead, appended to the refusal ("choose another --out").

    Use as a context manager, or ``acquire()`` / ``release()``. ``took_over`` is the stale lock's
    content when one was taken over.
    """

    def __init__(self, path, what: str, hint: str = ""):
        self.path = Path(path)
        self.what = what
        self.hint = hint
        self.token: Optional[str] = None
        self.took_over: Optional[dict] = None

    # -- helpers --------------------------------------------------------------------------------
    def _read(self):
        try:
            text = self.path.read_text()
        except FileNotFoundError:
            return None, None
        try:
            info = json.loads(text)
            if not isinstance(info, dict) or not isinstance(info.get("pid"), int):
                raise ValueError
        except ValueError:
            return text, {}
        return text, info

    def _describe(self, info: dict) -> str:
        return f"pid {info.get('pid')} on {info.get('host')}, since {info.get('time', '?')}"

    def _refuse(self, reason: str):
        hint = f"; {self.hint}" if self.hint else ""
        raise LockedError(f"{self.what} is {reason} (lock file {self.path}){hint}")

    # -- acquire / release ----------------------------------------------------------------------
    def acquire(self) -> "FileLock":
        if self.token is not None:
            raise RuntimeError(f"{self.path}: already held by this FileLock")
        for _ in range(5):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                self._handle_existing()
                continue
            token = secrets.token_hex(8)
            stat = _proc_stat(os.getpid())
            info = {
                "pid": os.getpid(), "host": socket.gethostname(),
                "start": stat[1] if stat else None, "token": token,
                "time": time.strftime("%Y-%m-%d %H:%M:%S"), "argv": sys.argv[:8],
            }
            with os.fdopen(fd, "w") as f:
                f.write(json.dumps(info))
                f.flush()
                os.fsync(f.fileno())
            self.token = token
            return self
        self._refuse("being locked and unlocked by other processes right now")

    def _handle_existing(self) -> None:
        """The lock exists: refuse a live holder, remove a stale one (then the caller retries)."""
        text, info = self._read()
        if text is None:
            return  # released meanwhile: retry
        if not info:
            try:
                age = time.time() - self.path.stat().st_mtime
            except FileNotFoundError:
                return
            if age < _FRESH_S:
                self._refuse("being locked by another process right now")
            owner = "an unreadable lock"
        else:
            if info.get("host") != socket.gethostname():
                self._refuse(
                    f"in use by {self._describe(info)} (another host: cannot tell whether it still runs; "
                    "delete the lock file if it does not)"
                )
            if _alive(info["pid"], info.get("start")):
                self._refuse(f"in use by {self._describe(info)}")
            owner = f"a lock of {self._describe(info)}, which no longer runs"
        with _guard(self.path.parent):
            try:
                if self.path.read_text() != text:
                    return  # someone else took it over meanwhile: look again
                self.path.unlink()
            except FileNotFoundError:
                return
        self.took_over = info or {}
        print(f"note: {self.what}: taking over the stale lock {self.path} ({owner})", file=sys.stderr)

    def release(self) -> None:
        if self.token is None:
            return
        try:
            _, info = self._read()
            if info and info.get("token") == self.token:
                self.path.unlink()
        except OSError:
            pass
        self.token = None

    @property
    def held(self) -> bool:
        return self.token is not None

    def __enter__(self) -> "FileLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def locked_run(fn):
    """Decorate ``train_run(cfg, out_dir, *, resume=..., ...)``: hold ``<out_dir>/.lock`` for the
    whole call (on rank 0 of a ``torchrun`` launch; other ranks write nothing), and remove the temp
    files of killed checkpoint writes once it is held."""
    sig = inspect.signature(fn)

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if int(os.environ.get("RANK", "0") or 0) != 0:
            return fn(*args, **kwargs)
        from .io import remove_temp_files

        try:
            out_dir = sig.bind(*args, **kwargs).arguments.get("out_dir")
        except TypeError:
            out_dir = None
        if out_dir is None:
            out_dir = kwargs.get("out_dir", args[1] if len(args) > 1 else None)
        if out_dir is None:  # the wrapped call raises its own TypeError
            return fn(*args, **kwargs)
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        lock = FileLock(
            out_dir / ".lock", f"training run {out_dir}",
            "wait for that training to end, or choose another --out",
        )
        with lock:
            remove_temp_files(out_dir)
            return fn(*args, **kwargs)

    return wrapper


def dataset_lock(root, dataset_id: str) -> FileLock:
    """The lock of dataset ``dataset_id`` under the Minari root ``root`` while it is written:
    ``<root>/<namespace>/.<name>.lock`` (a hidden file, which Minari's listing skips)."""
    target = Path(root) / dataset_id
    target.parent.mkdir(parents=True, exist_ok=True)
    return FileLock(
        target.parent / f".{target.name}.lock", f"dataset {dataset_id} under {root}",
        "another `defog collect` is writing it: wait for it to end, or write into another --out",
    )
