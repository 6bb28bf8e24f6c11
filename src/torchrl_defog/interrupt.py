"""SIGTERM stops a command as Ctrl-C does, and training stops between two steps.

A scheduler (Slurm), ``timeout``, a container stop and systemd send SIGTERM, then SIGKILL after a
grace period. Python's default for SIGTERM ends the process where it is: no checkpoint, worker
processes left behind, "leaked semaphore" warnings. Three pieces change that:

- :func:`sigterm_as_interrupt` (the ``defog`` commands, ``defog-hydra``, ``benchmarks/results.py``):
  within it, SIGTERM raises :class:`Terminated`, a ``KeyboardInterrupt``, so every place that
  saves on Ctrl-C saves on SIGTERM the same way; :func:`exit_code` is then 143 (128 + SIGTERM)
  instead of Ctrl-C's 130, as shells report the two signals.
- :func:`stop_at_step_boundaries` (the trainer's loop): within it, Ctrl-C and that SIGTERM do
  not raise where they land (in the middle of a step, after the batch was drawn or the dropout
  masks consumed the RNG) but at the next :func:`raise_pending`, which the trainer calls before
  each step: the checkpoint then holds whole steps, and a resumed run is the run that was never
  interrupted. A second Ctrl-C raises at once.
- :func:`pool_initializer` / :func:`run_task` / :func:`stop_workers`: a process pool whose
  workers save on a stop the parent forwards to them, and end cleanly (no leaked semaphores).

A second SIGTERM while the first is handled (a checkpoint being written; a scheduler signalling
every process of a job after the parent forwarded its own) is ignored; SIGKILL still ends the
process at once, and the atomic writes keep the last checkpoint whole.

Torch-free.

Examples:
    >>> import os, signal
    >>> from torchrl_defog.interrupt import Terminated, exit_code, sigterm_as_interrupt
    >>> with sigterm_as_interrupt():
    ...     try:
    ...         os.kill(os.getpid(), signal.SIGTERM)
    ...         import time; time.sleep(5)  # not reached: the handler raises first
    ...     except Terminated:
    ...         code = exit_code()
    >>> code
    143
"""
from __future__ import annotations

import os
import signal
import threading
from contextlib import contextmanager
from typing import Iterator, NoReturn, Optional

__all__ = ["Terminated", "EXIT_SIGINT", "EXIT_SIGTERM", "sigterm_as_interrupt", "stop_at_step_boundaries",
           "raise_pending", "raise_interrupted", "exit_code", "pool_initializer", "run_task", "stop_workers"]

EXIT_SIGINT = 128 + int(signal.SIGINT)  #: exit status after Ctrl-C (130)
EXIT_SIGTERM = 128 + int(signal.SIGTERM)  #: exit status after SIGTERM (143)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C raises ``KeyboardInterrupt`` (``except KeyboardInterrupt``
    handles both)."""


_RAISE, _DEFER, _HOLD = "raise", "defer", "hold"
_modes: list = []  # innermost last: raise where the signal lands, defer to raise_pending, hold (idle worker)
_pending: Optional[int] = None  # the signal received while deferring or holding
_terminated = False  # SIGTERM received since the outermost sigterm_as_interrupt / pool_initializer
_raised = False  # Terminated raised: later SIGTERMs are ignored


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _interrupt(signum: int) -> KeyboardInterrupt:
    global _raised
    if signum == signal.SIGTERM:
        _raised = True
        return Terminated("SIGTERM")
    return KeyboardInterrupt()


def _handle(signum, frame) -> None:
    global _pending, _terminated
    if signum == signal.SIGTERM:
        if _raised:
            return
        _terminated = True
    mode = _modes[-1] if _modes else _RAISE
    if mode == _RAISE:
        raise _interrupt(signum)
    if mode == _DEFER and signum == signal.SIGINT and _pending is not None:
        _pending = None  # Ctrl-C twice: now
        raise KeyboardInterrupt()
    if _pending is None:
        _pending = signum


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within: SIGTERM raises :class:`Terminated` (a ``KeyboardInterrupt``) in the main thread;
    the previous handler is restored after. A no-op outside the main thread."""
    global _terminated, _raised, _pending
    if not _main_thread():
        yield
        return
    if not _modes:
        _terminated = _raised = False
        _pending = None
    previous = signal.signal(signal.SIGTERM, _handle)
    _modes.append(_RAISE)
    try:
        yield
    finally:
        _modes.pop()
        signal.signal(signal.SIGTERM, previous)


@contextmanager
def stop_at_step_boundaries() -> Iterator[None]:
    """Within: Ctrl-C (where it raises ``KeyboardInterrupt``, Python's default) and SIGTERM
    (within :func:`sigterm_as_interrupt`) are held until :func:`raise_pending`; one still held
    when the block ends is raised then. A second Ctrl-C raises at once. Signals handled some
    other way are left alone. A no-op outside the main thread."""
    global _pending
    if not _main_thread():
        yield
        return
    took_int = signal.getsignal(signal.SIGINT) is signal.default_int_handler
    if took_int:
        signal.signal(signal.SIGINT, _handle)
    _modes.append(_DEFER)
    try:
        yield
    except BaseException:
        _pending = None  # what propagates ends the block; the signal's exit status stays (exit_code)
        raise
    finally:
        _modes.pop()
        if took_int:
            signal.signal(signal.SIGINT, signal.default_int_handler)
    raise_pending()


def raise_pending() -> None:
    """Raise the signal held by :func:`stop_at_step_boundaries` (or by an idle pool worker):
    :class:`Terminated` for SIGTERM, ``KeyboardInterrupt`` for Ctrl-C; nothing when none is."""
    global _pending
    signum, _pending = _pending, None
    if signum is not None:
        raise _interrupt(signum)


def raise_interrupted(message: str = "") -> NoReturn:
    """Raise :class:`Terminated` when this process received SIGTERM, else ``KeyboardInterrupt``
    (for code that learns of an interruption from a return value, such as ``train_run``'s
    ``interrupted``)."""
    raise (Terminated if _terminated else KeyboardInterrupt)(message)


def exit_code(err: Optional[BaseException] = None) -> int:
    """The exit status of an interrupted command: 143 when SIGTERM stopped it (received here, or
    ``err`` is :class:`Terminated`), 130 for Ctrl-C."""
    return EXIT_SIGTERM if _terminated or isinstance(err, Terminated) else EXIT_SIGINT


# -- process pools ---------------------------------------------------------------------------
def pool_initializer() -> None:
    """``ProcessPoolExecutor(initializer=pool_initializer)``: in each worker, Ctrl-C is ignored
    (the parent forwards a stop as SIGTERM, :func:`stop_workers`) and SIGTERM interrupts the task
    running in :func:`run_task`; between tasks it is held, and the next task ends at once."""
    global _terminated, _raised, _pending
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _modes[:] = [_HOLD]
    _terminated = _raised = False
    _pending = None
    signal.signal(signal.SIGTERM, _handle)


def run_task(fn, *args, **kwargs):
    """``pool.submit(run_task, fn, *args)``: ``fn(*args, **kwargs)`` in a worker set up by
    :func:`pool_initializer`, interruptible by SIGTERM (:class:`Terminated`, raised in the parent
    by ``result()``); in a worker that was stopped, the task does not start."""
    _modes.append(_RAISE)
    try:
        raise_pending()
        if _terminated:  # this worker was stopped during an earlier task: no new one starts
            raise Terminated("SIGTERM")
        return fn(*args, **kwargs)
    finally:
        _modes.pop()


def stop_workers(pool) -> None:
    """Stop a ``ProcessPoolExecutor`` whose workers run :func:`run_task`: SIGTERM to each worker
    (a running task saves and ends, as on SIGTERM), tasks not started are cancelled, and the
    workers are waited for (they end as the pool shuts down: nothing is killed, nothing leaks)."""
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        try:
            if proc.is_alive():
                os.kill(proc.pid, signal.SIGTERM)
        except (ProcessLookupError, ValueError):
            pass
    pool.shutdown(wait=True, cancel_futures=True)
