"""What ``instantiate(cfg.trainer)`` builds: one run of a registered method, ready to train."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

__all__ = ["MethodTrainer", "RunDirError", "run_status"]


class RunDirError(ValueError):
    """The run directory holds files of another run, or a run another process trains."""


def run_status(cfg, out_dir) -> str:
    """What ``out_dir`` holds for the run ``cfg``: ``"new"`` (nothing), ``"started"`` (its
    ``config.json``, with or without ``checkpoint.pt``: resumable), ``"finished"`` (``final.pt``).
    A ``config.json`` of another run raises :class:`RunDirError` naming the fields that differ.

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> from torchrl_defog.configs import get_preset
        >>> d = Path(tempfile.mkdtemp())
        >>> run_status(get_preset("tiny"), d)
        'new'
        >>> _ = (d / "config.json").write_text(get_preset("tiny").to_json())
        >>> run_status(get_preset("tiny"), d)
        'started'
        >>> run_status(get_preset("tiny", seed=1), d)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        torchrl_defog.hydra.trainers.RunDirError: '...' holds another run: seed (0 there, 1
        here); choose another run directory
    """
    out_dir = Path(out_dir)
    config = out_dir / "config.json"
    if not config.is_file():
        if (out_dir / "checkpoint.pt").exists() or (out_dir / "final.pt").exists():
            raise RunDirError(f"{str(out_dir)!r} holds checkpoints but no config.json: not a run directory of this project")
        return "new"
    saved = json.loads(config.read_text())
    want = json.loads(cfg.to_json())
    diff = sorted(k for k in set(saved) | set(want) if saved.get(k) != want.get(k))
    if diff:
        shown = ", ".join(f"{k} ({saved.get(k)!r} there, {want.get(k)!r} here)" for k in diff[:4])
        more = f" and {len(diff) - 4} more" if len(diff) > 4 else ""
        raise RunDirError(f"{str(out_dir)!r} holds another run: {shown}{more}; choose another run directory")
    return "finished" if (out_dir / "final.pt").is_file() else "started"


class MethodTrainer:
    """One training run of a registered method (``trainer=<method>`` configs build it).

    The run's :class:`~torchrl_defog.configs.RunConfig` is ``preset``'s (or the defaults) with
    ``fields`` on top; the method's :meth:`~torchrl_defog.trainers.algorithms.Method.check_fields`
    refuses, here already, a field it does not read set away from the preset.

    Args:
        method (str): a registered method name.
        out_dir (str or Path): the run directory.
        resume (bool or ``"auto"``): continue the run in ``out_dir``; ``"auto"`` (default)
            continues when ``out_dir`` holds this run (its ``config.json``), starts it otherwise.
        progress (bool): show a progress bar.
        **fields: :class:`~torchrl_defog.configs.RunConfig` fields (``preset`` among them).

    :meth:`train` skips a finished run (``final.pt`` there, same ``config.json``) and refuses a
    directory holding another run.

    Examples:
        >>> import tempfile
        >>> t = MethodTrainer(method="dt", out_dir=tempfile.mkdtemp(), preset="tiny", lr=1e-4)
        >>> # drop_rate: dt does not read it, tiny's value
        >>> t.cfg.method, t.cfg.lr, t.cfg.drop_rate
        ('dt', 0.0001, 0.5)
        >>> t.status()
        'new'
        >>> MethodTrainer(method="dt", out_dir=".", preset="tiny", drop_rate=0.3)
        Traceback (most recent call last):
        ...
        ValueError: method 'dt' does not read drop_rate (set to 0.3, preset/default 0.5): leave
        it at 0.5 or choose a method that reads it
    """

    def __init__(self, *, method: str, out_dir, resume: Any = "auto", progress: bool = False, **fields):
        from ..configs import PRESETS, RunConfig
        from ..trainers.algorithms import get_method

        preset = fields.get("preset")
        if preset is not None and preset not in PRESETS:
            raise ValueError(f"unknown preset {preset!r}; available: {', '.join(sorted(PRESETS))}")
        base = PRESETS[preset] if preset is not None else RunConfig(method=method)
        self.cfg = base.replace(**fields, method=method)
        get_method(method).check_fields(self.cfg)
        if resume not in ("auto", True, False):
            raise ValueError(f"resume must be true, false or auto, got {resume!r}")
        self.out_dir = Path(out_dir)
        self.resume = resume
        self.progress = bool(progress)

    def status(self) -> str:
        """:func:`run_status` of this run's directory."""
        return run_status(self.cfg, self.out_dir)

    def train(self) -> dict:
        """Train (or continue, or skip) the run; the dict of
        :func:`~torchrl_defog.trainers.recipe.train_run` with ``status``: ``"trained"``,
        ``"resumed"``, ``"skipped"`` (already finished) or ``"interrupted"``."""
        from ..errors import LockedError
        from ..trainers.recipe import train_run

        status = self.status()
        if status == "finished":
            return {"status": "skipped", "final": self.out_dir / "final.pt", "config": self.out_dir / "config.json"}
        resume = status == "started" if self.resume == "auto" else bool(self.resume)
        try:
            out = train_run(self.cfg, self.out_dir, resume=resume, progress=self.progress)
        except LockedError as err:
            raise RunDirError(str(err)) from None
        out["status"] = "interrupted" if out.get("interrupted") else "resumed" if resume else "trained"
        return out

    def __repr__(self) -> str:
        return f"MethodTrainer(method={self.cfg.method!r}, preset={self.cfg.preset!r}, out_dir={str(self.out_dir)!r})"
