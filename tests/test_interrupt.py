"""torchrl_defog.interrupt: SIGTERM as Ctrl-C, interruptions held to step boundaries, pool workers."""
import os
import signal
import time

import pytest

from torchrl_defog.interrupt import (EXIT_SIGINT, EXIT_SIGTERM, Terminated, exit_code, raise_interrupted,
                                     raise_pending, sigterm_as_interrupt, stop_at_step_boundaries)


def _signal(sig=signal.SIGTERM):
    os.kill(os.getpid(), sig)
    for _ in range(100):  # the handler runs in the main thread at the next bytecode; give it a few
        time.sleep(0.001)


def test_sigterm_raises_terminated_and_the_handler_is_restored():
    before = signal.getsignal(signal.SIGTERM)
    with sigterm_as_interrupt():
        with pytest.raises(Terminated):
            _signal()
        assert exit_code() == EXIT_SIGTERM == 143
        _signal()  # a second SIGTERM while the first is handled (a checkpoint being written): ignored
    assert signal.getsignal(signal.SIGTERM) is before
    assert issubclass(Terminated, KeyboardInterrupt)


def test_ctrl_c_gives_130_and_a_new_command_starts_afresh():
    with sigterm_as_interrupt():
        with pytest.raises(Terminated):
            _signal()
    with sigterm_as_interrupt():  # the outermost entry forgets the last command's signal
        assert exit_code() == EXIT_SIGINT == 130
        assert exit_code(Terminated()) == 143
        with pytest.raises(KeyboardInterrupt) as info:
            raise_interrupted("stopped")
        assert type(info.value) is KeyboardInterrupt


def test_a_step_boundary_block_holds_sigterm_until_raise_pending():
    with sigterm_as_interrupt():
        with pytest.raises(Terminated):
            with stop_at_step_boundaries():
                _signal()  # lands in the middle of a "step"
                finished = True  # the step goes on
                _signal()  # again: still one pending stop
                raise_pending()
                finished = False  # noqa: F841 - not reached
        assert finished
        with pytest.raises(Terminated):
            raise_interrupted()  # train_run's "interrupted" turned back into the signal's exception


def test_a_signal_held_when_the_block_ends_is_raised_then():
    with sigterm_as_interrupt():
        with pytest.raises(Terminated):
            with stop_at_step_boundaries():
                _signal()
        raise_pending()  # nothing left


def test_ctrl_c_is_held_too_and_a_second_one_raises_at_once():
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    with stop_at_step_boundaries():
        _signal(signal.SIGINT)  # held
        with pytest.raises(KeyboardInterrupt):
            _signal(signal.SIGINT)  # Ctrl-C twice: now
        raise_pending()  # the first one went with the second
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_without_the_command_line_sigterm_is_left_alone():
    before = signal.getsignal(signal.SIGTERM)
    with stop_at_step_boundaries():
        assert signal.getsignal(signal.SIGTERM) is before  # a library user's SIGTERM keeps its meaning
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with stop_at_step_boundaries():
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN  # a handler of one's own stays
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def test_an_exception_of_the_block_wins_over_a_held_signal():
    with sigterm_as_interrupt():
        with pytest.raises(ValueError):
            with stop_at_step_boundaries():
                _signal()
                raise ValueError("bad step")
        raise_pending()  # the held signal went with the exception
        assert exit_code() == 143  # ... but the exit status still says SIGTERM


def test_pool_workers_save_on_a_stop_forwarded_by_the_parent(tmp_path):
    """A pool whose tasks hold SIGTERM to a boundary: the parent's stop reaches the running
    task, which ends at its next boundary; a task not started does not start."""
    from concurrent.futures import ProcessPoolExecutor

    from torchrl_defog.interrupt import pool_initializer, run_task, stop_workers

    with sigterm_as_interrupt():
        with ProcessPoolExecutor(max_workers=1, initializer=pool_initializer) as pool:
            first = pool.submit(run_task, _boundary_task, str(tmp_path / "first"))
            second = pool.submit(run_task, _boundary_task, str(tmp_path / "second"))
            for _ in range(500):
                if (tmp_path / "first").exists():
                    break
                time.sleep(0.01)
            stop_workers(pool)
        with pytest.raises(Terminated):
            first.result()
        assert second.cancelled() or isinstance(second.exception(), Terminated)
    steps = int((tmp_path / "first").read_text())
    assert 1 <= steps < 1000  # ended at a boundary, not at its end
    assert not (tmp_path / "second").exists() or (tmp_path / "second").read_text() == "0"


def _boundary_task(path: str) -> int:
    """A task of 1000 "steps" of 10 ms, writing the steps done, stoppable between two steps."""
    from pathlib import Path

    done = 0
    try:
        with stop_at_step_boundaries():
            for _ in range(1000):
                raise_pending()
                Path(path).write_text(str(done))
                time.sleep(0.01)
                done += 1
    finally:
        Path(path).write_text(str(done))
    return done
