"""What ``--resume`` does besides loading the trainer state: check that the checkpoint is this
run's, and cut the run's CSV logs back to the checkpoint's step.

A run killed after its last checkpoint had logged steps the resumed run logs again; a kill in the
middle of a log write leaves half a line. :func:`truncate_csv_logs` drops both, so the logs of a
resumed run equal those of an uninterrupted one (TorchRL's CSV logger appends ``step,value``
lines; TensorBoard event files are left alone: TensorBoard shows the latest value of a step).
"""
from __future__ import annotations

from pathlib import Path
from typing import Union

from ..errors import CheckpointError
from .checkpoint import atomic_write_text

__all__ = ["truncate_csv_logs", "check_same_run", "RUN_IDENTITY"]

#: Config fields a resumed run must share with its checkpoint (the model, the data, the streams).
RUN_IDENTITY = ("method", "env", "dataset_id", "seed", "head", "hidden", "n_layer", "n_head", "context_len",
                "td3bc_hidden")


def _kept(line: str, max_step: int) -> bool:
    if not line.endswith("\n"):
        return False  # a write cut short by a kill
    step, sep, value = line.rstrip("\n").partition(",")
    if not sep:
        return False
    try:
        float(value)
        return int(step) <= max_step
    except ValueError:
        return False


def truncate_csv_logs(log_dir: Union[str, Path], max_step: int) -> list:
    """Keep the lines of every ``*.csv`` under ``log_dir`` whose step is ``<= max_step`` and that
    are whole; returns the files rewritten (each atomically)."""
    log_dir = Path(log_dir)
    changed = []
    if not log_dir.is_dir():
        return changed
    for f in sorted(log_dir.rglob("*.csv")):
        text = f.read_text(errors="replace")
        lines = text.splitlines(keepends=True)
        kept = [ln for ln in lines if _kept(ln, max_step)]
        if len(kept) != len(lines):
            atomic_write_text(f, "".join(kept))
            changed.append(f)
    return changed


def _dataset_id(d: dict):
    return d.get("dataset") or f"defog/{d.get('env')}/{d.get('level')}-v0"


def check_same_run(payload: dict, cfg, path) -> None:
    """Raise :class:`~torchrl_defog.errors.CheckpointError` when the checkpoint at ``path`` was
    written by a run with another model, dataset, method or seed than ``cfg``."""
    saved = payload.get("config")
    if not isinstance(saved, dict):
        raise CheckpointError(path, "is a checkpoint without its run's config")
    want = cfg.to_dict()
    diffs = []
    for name in RUN_IDENTITY:
        if name == "dataset_id":
            a, b = _dataset_id(saved), cfg.dataset_id
        elif name in saved and name in want:
            a, b = saved[name], want[name]
        else:
            continue
        if a != b:
            diffs.append(f"{name} {a!r} in the checkpoint, {b!r} requested")
    if diffs:
        raise CheckpointError(
            path, f"belongs to another run ({'; '.join(diffs)}): resume with that run's settings, or "
            "train into another --out"
        )
