"""Errors about bad inputs: one-line messages that name the file and what is wrong.

Torch-free (``defog --help`` imports it): the command line prints ``str(err)`` of these without a
traceback and exits non-zero.
"""
from __future__ import annotations

import os

__all__ = ["InputError", "CheckpointError", "UnsafeCheckpointError", "CheckpointWriteError", "DatasetError", "LockedError"]


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


class InputError(ValueError):
    """A file the user gave (checkpoint, dataset) cannot be used; ``str()`` is one line."""

    def __init__(self, path, problem: str):
        self.path = None if path is None else os.fspath(path)
        self.problem = _one_line(problem)
        super().__init__(self.problem if path is None else f"{self.path}: {self.problem}")

    def __reduce__(self):  # pickled with its two arguments (a worker process's error reaches the parent intact)
        return self.__class__, (self.path, self.problem)


class CheckpointError(InputError):
    """A checkpoint that cannot be loaded: missing pieces, corrupted, foreign, too new, or holding
    Python objects a safe load refuses (``torch.load(weights_only=True)``)."""


class UnsafeCheckpointError(CheckpointError):
    """A file that holds pickled Python objects, which loading would have to run as code."""


class CheckpointWriteError(CheckpointError):
    """Writing a checkpoint failed (disk full, I/O error); the previous file at that path is
    untouched. The ``OSError`` (when there was one) is ``__cause__``."""


class DatasetError(InputError):
    """A dataset that cannot be trained on: unreadable or truncated files, non-finite values,
    inconsistent lengths, or shapes that do not match its spaces or the env."""


class LockedError(FileExistsError):
    """Another live process holds the lock of a run directory or dataset being written."""

    def __init__(self, message: str):
        super().__init__(_one_line(message))

    def __str__(self) -> str:  # FileExistsError(msg) prints msg; keep it so with errno unset
        return self.args[0]
