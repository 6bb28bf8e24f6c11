"""Checkpoints that are safe to share and safe to kill: the trainers' name for :mod:`torchrl_defog.io`.

Everything lives in the base module :mod:`torchrl_defog.io` (so that the run lock, sweeps and
``defog convert`` need not import the trainers) and is re-exported here unchanged: safe
``torch.load(weights_only=True)`` loading with one-line refusals, atomic writes, conversion of old
checkpoints, :data:`CHECKPOINT_VERSION`.
"""
from __future__ import annotations

import sys
import types

from .. import io as _io
from ..io import (
    CHECKPOINT_VERSION,
    CheckpointError,
    CheckpointWriteError,
    UnsafeCheckpointError,
    atomic_write_text,
    check_plain,
    convert_checkpoint,
    load_checkpoint,
    remove_temp_files,
    require_keys,
    save_checkpoint,
    to_plain,
)

__all__ = list(_io.__all__)


class _CheckpointModule(types.ModuleType):
    """This module, with ``_fdopen`` (the temp files' opener, which tests replace to simulate a
    full disk) forwarded to :mod:`torchrl_defog.io`, whose writes use it."""

    @property
    def _fdopen(self):
        return _io._fdopen

    @_fdopen.setter
    def _fdopen(self, value):
        _io._fdopen = value


sys.modules[__name__].__class__ = _CheckpointModule
