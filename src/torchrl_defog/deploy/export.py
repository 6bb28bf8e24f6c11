"""``defog export``: a DeFog policy as one self-contained file that torch alone runs.

The file holds :class:`~torchrl_defog.deploy.controller.DeFogStep` traced by ``torch.export``
for a fixed number of robots ``N`` (one file per batch size): one step in, one action out, the
context as explicit state tensors::

    step(observation [N, obs_dim] f32, delivered [N] bool, age [N] i64, reward [N] f32,
         start [N] bool, target_return [N] f32, frame_return [N] f32, *state)
        -> (action [N, act_dim] f32, *new_state)

(``frame_return``: the true cumulative reward before the frame's step if known, else NaN.)

``state`` is the 12 tensors named in ``defog.json`` (14 with a predictor; all zeros before the
first step; each row's first step has ``start=True``). ``defog.json`` (metadata inside the file) lists the inputs,
the state names / shapes / dtypes, ``obs_dim``, ``act_dim``, ``context_len``,
``max_drop_span``, the env and target return of the checkpoint, and the predictor's sizes.

With ``predictor=`` (``--predictor dynamics.pt``) the file holds the dynamics model too and fills
lost and late frames itself, as :class:`~torchrl_defog.deploy.DeFogController` does: the rollout
through the actions sent since a frame was taken is a ``torch.while_loop`` of as many model steps
as the oldest frame needs (none for on-time frames). A TorchScript file cannot branch on data:
its fill always runs ``max_drop_span + 1`` masked model steps (same actions, slower).

Formats:

- ``"program"`` (default): ``torch.export.save`` of the exported program; load it with
  ``torch.export.load(path, extra_files={"defog.json": ""}).module()`` (portable: any machine
  with the same torch version);
- ``"aoti"``: AOTInductor package (compiled C++ for this CPU; needs a C++ compiler at export
  time, ~30-40 s on 2 cores); load with ``torch._inductor.aoti_load_package(path)``; ~5x faster
  per step than eager;
- ``"torchscript"``: ``torch.jit.trace`` (``torch.jit.load``), the fallback taken automatically
  when ``torch.export`` fails.

:func:`load_exported` wraps any of them in :class:`ExportedPolicy`, which has the controller's
``reset`` / ``act`` interface (input checks included).
"""
from __future__ import annotations

import copy
import json
import shutil
import tempfile
import warnings
import zipfile
from pathlib import Path
from typing import Union

import torch

from .controller import _Streaming

__all__ = ["export_policy", "load_exported", "ExportedPolicy", "INPUT_NAMES"]

INPUT_NAMES = ("observation", "delivered", "age", "reward", "start", "target_return", "frame_return")
FORMAT_VERSION = 1
_META = "defog.json"


def _example_inputs(step, n: int) -> tuple:
    return (
        torch.zeros(n, step.obs_dim), torch.ones(n, dtype=torch.bool), torch.zeros(n, dtype=torch.long),
        torch.zeros(n), torch.ones(n, dtype=torch.bool), torch.zeros(n), torch.full((n,), float("nan")),
        *step.initial_state(n),
    )


def export_policy(source, out: Union[str, Path], *, batch_size: int = 1, format: str = "program",
                  predictor=None, zero_span: bool = False) -> dict:
    """Writes the policy of ``source`` (a checkpoint path or a
    :class:`~torchrl_defog.deploy.DeFogController`) to ``out`` for ``batch_size`` robots.
    Returns the metadata written (``"format"`` says which format was used).

    ``predictor`` (a :class:`~torchrl_defog.modules.DynamicsModel` or the path of its
    ``dynamics.pt``) and ``zero_span`` go into the file with a checkpoint path (a controller
    carries its own: build it with ``DeFogController(..., predictor=...)``).

    Examples:
        >>> import tempfile, torch
        >>> from pathlib import Path
        >>> from torchrl_defog.modules import DeFogActor, DynamicsModel, make_defog_policy
        >>> from torchrl_defog.deploy import DeFogController, export_policy, load_exported
        >>> cfg = DeFogActor.default_config()
        >>> cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 16, 1, 1, 32
        >>> ctrl = DeFogController(make_defog_policy(DeFogActor(4, 2, cfg, max_drop_span=8)), context_len=3,
        ...                        predictor=DynamicsModel(4, 2, hidden=16, depth=1))
        >>> path = Path(tempfile.mkdtemp()) / "policy.pt2"
        >>> meta = export_policy(ctrl, path)
        >>> meta["format"], meta["predictor"]["observation_dim"], len(meta["state"])
        ('program', 4, 14)
        >>> pol = load_exported(path)                      # torch alone, the predictor inside
        >>> frames = torch.randn(2, 4)
        >>> a = [pol.reset(frames[0], 10.0), ctrl.reset(frames[0], 10.0)]
        >>> a = [pol.act(None, 1.0), ctrl.act(None, 1.0)]                      # lost
        >>> a = [pol.act(frames[1], 1.0, age=1), ctrl.act(frames[1], 1.0, age=1)]  # late
        >>> torch.allclose(a[0], a[1], atol=1e-5), torch.allclose(pol.estimate, ctrl.estimate, atol=1e-5)
        (True, True)
    """
    from .controller import DeFogController

    if format not in ("program", "aoti", "torchscript"):
        raise ValueError(f"format must be 'program', 'aoti' or 'torchscript', got {format!r}.")
    if int(batch_size) < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}.")
    n = int(batch_size)
    if isinstance(source, DeFogController):
        if predictor is not None or zero_span:
            raise ValueError("export_policy(controller, predictor=/zero_span=): the controller carries its "
                             "own fill; build it with DeFogController(..., predictor=..., zero_span=...)")
        ctrl = source
    else:
        ctrl = DeFogController.from_checkpoint(source, device="cpu", predictor=predictor, zero_span=zero_span)
    step = copy.deepcopy(ctrl.step_module).cpu().eval()
    for p in step.parameters():
        p.requires_grad_(False)
    args = _example_inputs(step, n)
    meta = {
        "format_version": FORMAT_VERSION, "batch_size": n, "obs_dim": step.obs_dim, "act_dim": step.act_dim,
        "context_len": step.context_len, "max_drop_span": step.max_drop_span,
        "env": getattr(ctrl, "env", None), "method": getattr(ctrl, "method", None),
        "target_return": getattr(ctrl, "target_return", None),
        "inputs": list(INPUT_NAMES),
        "state": [{"name": name, "shape": list(t.shape), "dtype": str(t.dtype).replace("torch.", "")}
                  for name, t in zip(step.state_names, args[len(INPUT_NAMES):])],
        "predictor": None if step.predictor is None else {**step.predictor.model.config(),
                                                          "zero_span": step.zero_span},
        "torch": torch.__version__,
    }
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    # written under its final name in a hidden temp directory (archives name their root after
    # the file), then moved into place
    tmp_dir = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}."))
    tmp = tmp_dir / (out.stem + ".pt2")
    program = None
    if format != "torchscript":
        try:
            with torch.no_grad():
                program = torch.export.export(step, args)
        except Exception as err:  # noqa: BLE001 - any export failure falls back to TorchScript
            warnings.warn(f"torch.export failed ({type(err).__name__}: {str(err)[:200]}); writing TorchScript.",
                          stacklevel=2)
    if program is None:
        meta["format"] = "torchscript"
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            traced = torch.jit.trace(step, args, check_trace=False)
        torch.jit.save(traced, str(tmp), _extra_files={_META: json.dumps(meta)})
    elif format == "aoti":
        meta["format"] = "aoti"
        torch._inductor.aoti_compile_and_package(
            program, package_path=str(tmp), inductor_configs={"aot_inductor.metadata": {_META: json.dumps(meta)}}
        )
    else:
        meta["format"] = "program"
        torch.export.save(program, str(tmp), extra_files={_META: json.dumps(meta)})
    tmp.replace(out)
    shutil.rmtree(tmp_dir, ignore_errors=True)
    return meta


class ExportedPolicy(_Streaming):
    """An exported policy file with :class:`~torchrl_defog.deploy.DeFogController`'s
    ``reset`` / ``act`` interface (same input checks; the number of robots is the file's)."""

    def __init__(self, path: Union[str, Path], *, nonfinite: str = "drop"):
        self._init_streaming(nonfinite)
        self.path = Path(path)
        self.fn, self.meta = _load(self.path)
        m = self.meta
        self.obs_dim, self.act_dim = int(m["obs_dim"]), int(m["act_dim"])
        self.context_len, self.max_drop_span = int(m["context_len"]), int(m["max_drop_span"])
        self.batch_size = int(m["batch_size"])
        self.target_return = m.get("target_return")
        self.state_names = tuple(s["name"] for s in m["state"])
        self.device = torch.device("cpu")

    def _initial_state(self, n: int) -> tuple:
        if n != self.batch_size:
            raise ValueError(f"{self.path} was exported for {self.batch_size} robot(s), got {n} observations.")
        return tuple(torch.zeros(s["shape"], dtype=getattr(torch, s["dtype"])) for s in self.meta["state"])

    def _step(self, *args):
        with torch.inference_mode():
            return tuple(self.fn(*args))


def _archive_kind(path: Path) -> str:
    try:
        names = zipfile.ZipFile(path).namelist()
    except (zipfile.BadZipFile, OSError):
        return "unknown"
    if any("/data/aotinductor/" in n for n in names):
        return "aoti"
    if any("/code/__torch__/" in n for n in names):
        return "torchscript"
    if any(n.endswith("/models/model.json") for n in names):
        return "program"
    return "unknown"


def _load(path: Path):
    """``(callable step, metadata)`` of a file written by :func:`export_policy`."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"no exported policy at {path}")
    kind = _archive_kind(Path(path))
    try:
        if kind == "program":
            extra = {_META: ""}
            program = torch.export.load(str(path), extra_files=extra)
            return program.module(), json.loads(extra[_META])
        if kind == "aoti":
            model = torch._inductor.aoti_load_package(str(path))
            return model, json.loads(model.get_metadata()[_META])
        if kind == "torchscript":
            extra = {_META: ""}
            model = torch.jit.load(str(path), _extra_files=extra)
            return model, json.loads(extra[_META])
    except Exception as err:  # noqa: BLE001
        raise ValueError(f"{path} is not a policy written by defog export ({kind}: {type(err).__name__}: "
                         f"{str(err)[:200]}).") from None
    raise ValueError(f"{path} is not a policy written by defog export (not a torch.export / AOTInductor / "
                     "TorchScript archive).")


def load_exported(path: Union[str, Path], **kwargs) -> ExportedPolicy:
    """:class:`ExportedPolicy` for a file written by :func:`export_policy` (any format)."""
    return ExportedPolicy(path, **kwargs)
