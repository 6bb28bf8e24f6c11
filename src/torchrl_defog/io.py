"""Low-level file helpers: checkpoints that are safe to share and safe to kill, atomic writes.

A base utility (torch and :mod:`torchrl_defog.errors` only), used by the trainers
(:mod:`torchrl_defog.trainers.checkpoint` re-exports everything here), the run lock, sweeps and
``defog convert``.

**No code in a checkpoint.** A checkpoint holds tensors and plain Python data only (dicts, lists,
tuples, str, int, float, bool, None): the config as a dict of primitives, RNG states as tensors,
sampler and hook states as tensors and numbers. :func:`save_checkpoint` refuses anything else
(``TypeError`` naming the entry) and :func:`load_checkpoint` reads with
``torch.load(weights_only=True)``, which never runs code a file carries. A file that a safe load
refuses (a pickle of arbitrary objects, e.g. a checkpoint of another library or a malicious one)
raises :class:`~torchrl_defog.errors.CheckpointError`; one made by an older torchrl_defog can be
rewritten with ``defog convert OLD NEW --trust`` (:func:`convert_checkpoint`), which is the only
place that unpickles, and only when asked to.

**Atomic writes.** :func:`save_checkpoint` writes a temp file in the same directory, fsyncs it,
``os.replace``-s it onto the target and fsyncs the directory: until the rename the previous
checkpoint is the file at ``path`` (whole and loadable), after it the new one is; the rename also
drops the old one. A kill at any moment leaves one of the two, plus at most a stale temp file
(``.<name>.<random>.tmp``, removed by :func:`remove_temp_files` when a run resumes). A write that
fails (disk full) removes its temp file, leaves ``path`` as it was and raises
:class:`~torchrl_defog.errors.CheckpointWriteError`.

**Clear refusals.** Missing, empty, truncated, non-checkpoint, foreign and too-new files each raise
a one-line error naming the file and the problem. Every checkpoint carries ``checkpoint_version``
(:data:`CHECKPOINT_VERSION`).
"""
from __future__ import annotations

import dataclasses
import enum
import os
import pickle
import re
import tempfile
import zipfile
from collections import OrderedDict
from pathlib import Path, PurePath
from typing import Any, Callable, Union

import torch

from .errors import CheckpointError, CheckpointWriteError, UnsafeCheckpointError

__all__ = [
    "save_checkpoint",
    "load_checkpoint",
    "convert_checkpoint",
    "check_plain",
    "require_keys",
    "atomic_write_text",
    "remove_temp_files",
    "CHECKPOINT_VERSION",
    "CheckpointError",
    "CheckpointWriteError",
    "UnsafeCheckpointError",
]

#: 1: torch pickles (loaded unsafely before); 2: tensors and plain data only, checked at save time.
#: A version-1 file that a safe load accepts is read as it is (the layout did not change).
CHECKPOINT_VERSION = 2

_PLAIN_TYPES = (type(None), bool, int, float, complex, str, bytes, torch.Size, torch.dtype, torch.device)
_DICT_TYPES = (dict, OrderedDict)
_TENSOR_TYPES = (torch.Tensor, torch.nn.Parameter)
_TEMP_RE = re.compile(r"^\.[^/]+\.(pt|json|csv)\.[A-Za-z0-9_]+\.tmp$")  # _atomic_write temp names
_fdopen = os.fdopen  # the temp file's opener (tests replace it to simulate a full disk)


# -- what a checkpoint may hold ------------------------------------------------------------------
def check_plain(obj: Any, where: str = "payload") -> None:
    """Raise ``TypeError`` naming the first entry of ``obj`` that is not a tensor or plain data.

    Types are checked exactly: a ``numpy.float64`` is a ``float`` subclass but pickles as a numpy
    object, which ``torch.load(weights_only=True)`` refuses.
    """
    t = type(obj)
    if t in _TENSOR_TYPES or t in _PLAIN_TYPES:
        return
    if t in _DICT_TYPES:
        for k, v in obj.items():
            if type(k) not in (str, int):
                raise TypeError(
                    f"checkpoint {where} has a key {k!r} of type {type(k).__module__}.{type(k).__qualname__}: "
                    "checkpoint keys must be str or int"
                )
            check_plain(v, f"{where}[{k!r}]")
        return
    if t in (list, tuple):
        for i, v in enumerate(obj):
            check_plain(v, f"{where}[{i}]")
        return
    raise TypeError(
        f"checkpoint {where} is a {t.__module__}.{t.__qualname__}: a checkpoint holds only tensors and "
        "plain Python data (dict, list, tuple, str, int, float, bool, None) so that loading it runs no "
        "code; convert it (torch.as_tensor(x), x.tolist(), float(x), a dict of its fields)"
    )


def to_plain(obj: Any, where: str = "payload") -> Any:
    """``obj`` with numpy arrays / scalars, paths, enums, sets and dataclasses made into tensors and
    plain data (for converting old checkpoints); raises ``TypeError`` for anything else."""
    import numpy as np

    t = type(obj)
    if t in _TENSOR_TYPES:
        return obj.detach() if t is torch.nn.Parameter else obj
    if t in _PLAIN_TYPES:
        return obj
    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            return to_plain(obj.tolist(), where)
        return torch.from_numpy(np.array(obj))
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, enum.Enum):
        return to_plain(obj.value, where)
    if isinstance(obj, PurePath):
        return str(obj)
    for base in (bool, int, float, str):  # subclasses (an IntEnum was handled above)
        if isinstance(obj, base):
            return base(obj)
    if isinstance(obj, dict):
        out = OrderedDict() if isinstance(obj, OrderedDict) else {}
        for k, v in obj.items():
            k = to_plain(k, f"{where} key")
            if type(k) not in (str, int):
                k = str(k)
            out[k] = to_plain(v, f"{where}[{k!r}]")
        if isinstance(out, OrderedDict) and isinstance(getattr(obj, "_metadata", None), dict):  # module versions
            out._metadata = to_plain(obj._metadata, f"{where}._metadata")
        return out
    if isinstance(obj, (list, tuple)):
        items = [to_plain(v, f"{where}[{i}]") for i, v in enumerate(obj)]
        return tuple(items) if isinstance(obj, tuple) else items
    if isinstance(obj, (set, frozenset)):
        return [to_plain(v, f"{where} item") for v in sorted(obj, key=repr)]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_plain(getattr(obj, f.name), f"{where}.{f.name}") for f in dataclasses.fields(obj)}
    raise TypeError(f"checkpoint {where}: cannot convert a {t.__module__}.{t.__qualname__} to plain data")


# -- writing -------------------------------------------------------------------------------------
def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class _Writer:
    """The temp file as ``torch.save`` sees it: records the ``OSError`` of a failed write (torch
    turns it into a ``RuntimeError``) so that the error reported is the real one."""

    def __init__(self, f):
        self.f = f
        self.error = None

    def write(self, data):
        try:
            return self.f.write(data)
        except OSError as err:
            self.error = err
            raise

    def flush(self):
        self.f.flush()


def _atomic_write(path: Path, write: Callable[[Any], None], what: str) -> Path:
    path = Path(path)
    existed = path.exists()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as err:
        raise CheckpointWriteError(path, f"cannot write the {what}: {err}") from err
    writer = None
    try:
        with _fdopen(fd, "wb") as f:
            writer = _Writer(f)
            write(writer)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)  # the old file stays whole until this rename, which drops it
    except BaseException as err:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        cause = writer.error if writer is not None and writer.error is not None else err
        if isinstance(err, (OSError, RuntimeError)) or cause is not err:
            kept = "the previous file there is unchanged" if existed else "nothing was written"
            raise CheckpointWriteError(path, f"cannot write the {what} ({cause}); {kept}") from cause
        raise
    _fsync_dir(path.parent)
    return path


def save_checkpoint(path: Union[str, Path], payload: dict) -> Path:
    """Write ``payload`` (tensors and plain data, see :func:`check_plain`) to ``path`` atomically
    with ``checkpoint_version``; returns ``path``.

    Raises ``TypeError`` for a payload that a safe load would refuse, and
    :class:`~torchrl_defog.errors.CheckpointWriteError` when writing fails (``path`` unchanged).
    """
    if type(payload) not in _DICT_TYPES:
        raise TypeError(f"a checkpoint payload is a dict, got {type(payload).__name__}")
    payload = {**payload, "checkpoint_version": CHECKPOINT_VERSION}
    check_plain(payload)
    return _atomic_write(Path(path), lambda f: torch.save(payload, f), "checkpoint")


def atomic_write_text(path: Union[str, Path], text: str) -> Path:
    """Write ``text`` to ``path`` as :func:`save_checkpoint` writes (temp file, fsync, rename)."""
    return _atomic_write(Path(path), lambda f: f.write(text.encode("utf-8")), "file")


def remove_temp_files(directory: Union[str, Path]) -> list:
    """Remove the temp files that killed writers left in ``directory`` (call it only while no
    other process writes there, e.g. holding the run's lock); returns the removed paths."""
    removed = []
    directory = Path(directory)
    if not directory.is_dir():
        return removed
    for p in directory.iterdir():
        if p.is_file() and _TEMP_RE.match(p.name):
            try:
                p.unlink()
                removed.append(p)
            except OSError:
                pass
    return removed


# -- reading -------------------------------------------------------------------------------------
def _first_line(text: str) -> str:
    for line in str(text).splitlines():
        if line.strip():
            return line.strip()
    return str(text).strip()


def _check_container(path: Path) -> None:
    """Refuse files that are no PyTorch checkpoint at all before torch reads them."""
    if path.is_dir():
        hint = next((f"; did you mean {path / n}?" for n in ("final.pt", "checkpoint.pt") if (path / n).is_file()), "")
        raise CheckpointError(path, f"is a directory, not a checkpoint file{hint}")
    size = path.stat().st_size
    if size == 0:
        raise CheckpointError(path, "is empty (0 bytes), not a checkpoint (an interrupted copy or download?)")
    with open(path, "rb") as f:
        head = f.read(4)
    if head == b"PK\x03\x04":  # torch's zip format
        try:
            with zipfile.ZipFile(path) as z:
                names = z.namelist()
        except (zipfile.BadZipFile, OSError, ValueError, EOFError):
            raise CheckpointError(
                path, f"is truncated or corrupted: a PyTorch zip archive without a readable directory at its end "
                f"({size} bytes); was the copy or download cut short?"
            ) from None
        if not any(n == "data.pkl" or n.endswith("/data.pkl") for n in names):
            raise CheckpointError(path, "is a zip archive but not a PyTorch checkpoint (no data.pkl in it)")
        return
    if head[:1] == b"\x80":  # a pickle: torch's legacy (pre-zip) format; the safe load decides
        return
    raise CheckpointError(
        path, f"is not a checkpoint: neither a PyTorch zip archive nor a legacy PyTorch file (it starts with {head!r})"
    )


def _unsafe_refusal(path: Path, err: Exception) -> CheckpointError:
    """The error for a file a safe load refuses: unsafe pickled objects, or unreadable pickle."""
    text = str(err)
    inner = re.search(r"WeightsUnpickler error:\s*([^\n]*)", text)
    culprit = re.search(r"GLOBAL ([\w.]+)", text)
    if culprit is None:
        detail = _first_line(inner.group(1) if inner else text)
        return CheckpointError(path, f"is corrupted: a safe load cannot read it ({detail})")
    return UnsafeCheckpointError(
        path,
        f"refused: it holds a pickled Python object ({culprit.group(1)}) that loading would have to run as "
        "code, and checkpoints hold only tensors and plain data. If you made this file yourself with an "
        f"older torchrl_defog, convert it: defog convert {path} NEW.pt --trust (this runs the code it "
        "carries: never for a file from someone else)",
    )


def load_checkpoint(path: Union[str, Path], *, trust: bool = False) -> dict:
    """Load a checkpoint with ``torch.load(weights_only=True)`` (no code runs) and check it.

    ``trust=True`` unpickles without restriction (it runs whatever code the file carries): only
    :func:`convert_checkpoint` uses it, on the user's explicit ``--trust``.

    Raises ``FileNotFoundError`` for a missing file and
    :class:`~torchrl_defog.errors.CheckpointError` (one line: the file and the problem) for a
    directory, an empty, truncated, corrupted or non-checkpoint file, one that a safe load refuses,
    or one of a newer format version.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint {str(path)!r} does not exist")
    _check_container(path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=not trust)
    except pickle.UnpicklingError as err:
        if trust:
            raise CheckpointError(path, f"is corrupted: it cannot be unpickled ({_first_line(err)})") from None
        raise _unsafe_refusal(path, err) from None
    except Exception as err:  # torch's zip reader: RuntimeError, OSError, EOFError, ...
        raise CheckpointError(
            path, f"is corrupted or not a PyTorch checkpoint ({type(err).__name__}: {_first_line(err)})"
        ) from None
    if not isinstance(payload, dict):
        raise CheckpointError(path, f"holds a {type(payload).__name__}, not a torchrl_defog checkpoint")
    if "checkpoint_version" not in payload:
        keys = sorted(map(str, payload))
        shown = ", ".join(keys[:4]) + (", ..." if len(keys) > 4 else "")
        raise CheckpointError(
            path, f"is a PyTorch file but not a torchrl_defog checkpoint (no 'checkpoint_version'; keys: {shown or 'none'})"
        )
    version = payload["checkpoint_version"]
    if type(version) is not int or version < 1:
        raise CheckpointError(path, f"has an invalid checkpoint_version {version!r}")
    if version > CHECKPOINT_VERSION:
        raise CheckpointError(
            path, f"has checkpoint format version {version}, newer than this torchrl_defog reads "
            f"(up to {CHECKPOINT_VERSION}): upgrade torchrl_defog to load it"
        )
    return payload


def require_keys(payload: dict, path, *keys: str, what: str = "checkpoint") -> dict:
    """Raise :class:`~torchrl_defog.errors.CheckpointError` unless ``payload`` has every key."""
    missing = [k for k in keys if k not in payload]
    if missing:
        raise CheckpointError(
            path, f"is a {what} without {', '.join(repr(k) for k in missing)} (keys: {', '.join(sorted(map(str, payload)))})"
        )
    return payload


def convert_checkpoint(src: Union[str, Path], dst: Union[str, Path], *, trust: bool = False) -> dict:
    """Rewrite the checkpoint ``src`` as a current one at ``dst`` (tensors and plain data only).

    A file that a safe load reads needs no ``trust``. One that holds pickled Python objects
    (checkpoints of older torchrl_defog versions with numpy arrays, config objects, ...) is
    unpickled only with ``trust=True``, which runs any code it carries: only for files you made.
    Returns ``{"source_version", "unsafe"}``.
    """
    src, dst = Path(src), Path(dst)
    try:
        payload, unsafe = load_checkpoint(src), False
    except UnsafeCheckpointError:
        if not trust:
            raise CheckpointError(
                src, "holds pickled Python objects that loading would run as code; convert it only if you "
                "made this file yourself, with --trust (trust=True)"
            ) from None
        payload, unsafe = load_checkpoint(src, trust=True), True
    version = payload.get("checkpoint_version")
    try:
        plain = to_plain(payload)
    except TypeError as err:
        raise CheckpointError(src, f"cannot be converted: {err}") from None
    save_checkpoint(dst, plain)
    return {"source_version": version, "unsafe": unsafe}
