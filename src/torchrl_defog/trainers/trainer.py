"""The offline training loop: the package's stages on TorchRL's :class:`torchrl.trainers.Trainer`.

Offline Decision-Transformer training has no data collector (TorchRL's sota ``dt.py`` writes its
loop by hand). :class:`OfflineTrainer` runs the offline stages in TorchRL's own loop
(:attr:`OfflineTrainer.loop`, a ``torchrl.trainers.Trainer``): an offline data source in the
pattern of TorchRL's ``OfflinePretrainingCollector`` yields one batch per step drawn from the replay
buffer, and an ``OptimizationStepper`` does the step (loss, backward, clip after backward --
TorchRL's sota ``dt.py`` clips before, a no-op --, optimiser, scheduler). Measured at the ``base``
preset, TorchRL's loop runs at 0.994x the steps/s of the hand-written loop it replaced (0.975x
on a noisier machine) and trains bit-identical weights
(``benchmarks/bench_trainer_loop.py``, docs/architecture.md).

The package's stages, in the order they fire within one step:

``pre_step``      ``op(trainer)`` before sampling (stage switches live here)
``batch_process`` ``op(batch) -> batch`` after sampling
``post_loss``     ``op(trainer, loss_td)`` after the loss, before backward
``post_optim``    ``op(trainer)`` after the optimiser step
``post_step``     ``op(trainer, logs)`` at the end of a step (logging, eval, checkpoints)
``end``           ``op(trainer)`` once, when training ends or is interrupted

TorchRL's own hooks (``LogScalar``, ``LRSchedulerHook``, ``EarlyStopping``, any
``TrainerHookBase``) register at TorchRL's stage names (:data:`TORCHRL_STAGES`) and run in
TorchRL's loop with its call signatures: an offline step is one collected batch (the sampled one)
of one optimisation step, so the per-batch stages (``pre_steps_log``, ``post_steps``,
``post_steps_log``) fire every step with it (less its ``("collector", "mask")``, which TorchRL's
loop would read back to the host to count frames) and ``collected_frames`` counts steps; a
``post_optim`` op that takes no argument is TorchRL's (one that takes the trainer is the
package's); the ``*_log`` ops' dicts go to :attr:`~OfflineTrainer.logger` and ``_log_dict`` (where
``EarlyStopping`` reads its metric); ``register_module`` components are checkpointed with the
trainer; ``request_stop`` ends the run at the end of the step.
"""
from __future__ import annotations

import math
import time
from typing import Callable, Dict, List, Optional

import torch
from tensordict import TensorDictBase

from ._optim import StepLogs, make_optimizer, sum_losses, warmup_schedule
from ._loop import TORCHRL_STAGES, _OfflineBatches, _takes_no_argument, _TorchRLLoop, _UpdateStepper
from ._trainer_state import load_trainer_state, trainer_state
from ..interrupt import stop_at_step_boundaries

__all__ = ["OfflineTrainer", "StepLogs", "make_optimizer", "warmup_schedule", "sum_losses"]

STAGES = ("pre_step", "batch_process", "post_loss", "post_optim", "post_step", "end")


def _all_modules(root: torch.nn.Module):
    """Every module reachable from ``root``, including the networks TorchRL losses keep as plain
    attributes (``loss.actor_network`` is not a registered submodule: its parameters live in
    ``loss.actor_network_params``)."""
    seen, stack = set(), [root]
    while stack:
        module = stack.pop()
        if id(module) in seen:
            continue
        seen.add(id(module))
        yield module
        stack.extend(module.children())
        stack.extend(v for v in vars(module).values() if isinstance(v, torch.nn.Module))


class OfflineTrainer:
    """Offline training with the package's stages and TorchRL's hooks, in TorchRL's loop.

    :attr:`loop` is the ``torchrl.trainers.Trainer`` that runs the steps (see the module's
    docstring); TorchRL hooks register on this trainer (``hook.register(trainer)``) or on
    :attr:`loop` directly, and the package's stages are fired from inside it.

    Args:
        loss_module: a TorchRL loss (``DTLoss``, ``OnlineDTLoss``, ``TD3BCLoss``, ...); its
            ``loss_*`` outputs are summed.
        replay_buffer: anything with ``.sample()`` returning a TensorDict.
        optimizer: the optimiser (see :func:`make_optimizer`); hooks may replace it.
        total_steps: gradient steps over all stages.
        scheduler: optional LR scheduler stepped after every optimiser step.
        grad_clip: max gradient norm, applied after ``backward()``; ``None`` or 0 disables.
        progress: show a tqdm progress bar with losses and steps/s.
        distributed: wrap the loss in ``torch.nn.parallel.DistributedDataParallel`` (needs an
            initialised process group, see :mod:`torchrl_defog.trainers.distributed`); the wrapper
            is rebuilt whenever a hook replaces the optimiser (the set of trainable parameters
            changes at the freeze-trunk switch).
        device: where the loss module lives; batches not already there are moved to it
            (``non_blocking``). ``None``: use batches where they are.
        precision: ``"fp32"`` or ``"bf16"`` (the loss forward under ``torch.autocast`` to
            bfloat16; parameters, gradients and optimiser state stay fp32, the DeFog actors
            return fp32 outputs so loss terms are reduced in fp32).
        compile: ``torch.compile`` every compilable actor network inside ``loss_module`` (the
            DeFog actors) for the duration of :meth:`train`. If compilation fails, a warning
            names the reason and the step runs eagerly. Refused on CPUs (measured slower than
            eager there) unless ``allow_cpu_compile``.
        check_every: how often the non-finite-loss check reads the device (``None``: every step
            on CPU, where it costs nothing, every 50 steps elsewhere). The error names the first
            bad step; with a deferred check the weights have taken the bad updates since, so no
            checkpoint is written after it (the last periodic one is the clean state).
        allow_slow_precision: run ``precision="bf16"`` on a CPU without fast bf16 matmuls
            (refused otherwise, see :func:`~torchrl_defog.devices.check_precision_speed`).
        allow_cpu_compile: ``compile=True`` on a CPU, where it measured slower than eager
            (refused otherwise, see :func:`~torchrl_defog.devices.check_compile`).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_defog.trainers import OfflineTrainer, make_optimizer
        >>> class Loss(torch.nn.Module):
        ...     def __init__(self):
        ...         super().__init__()
        ...         self.w = torch.nn.Parameter(torch.ones(1))
        ...     def forward(self, td):
        ...         return TensorDict({"loss_l2": ((self.w * td["x"]) ** 2).mean()}, [])
        >>> class Buffer:
        ...     def sample(self):
        ...         return TensorDict({"x": torch.ones(4)}, [4])
        >>> loss = Loss()
        >>> trainer = OfflineTrainer(loss, Buffer(), make_optimizer(loss, lr=0.1,
        ...                                                         weight_decay=0.0),
        ...                          total_steps=20, progress=False)
        >>> seen = []
        >>> trainer.register_op("post_step", lambda tr, logs: seen.append(tr.step))
        >>> trainer.train()
        >>> seen[-1], bool(loss.w.detach() < 1.0)
        (20, True)
    """

    def __init__(
        self,
        loss_module: torch.nn.Module,
        replay_buffer,
        optimizer: torch.optim.Optimizer,
        *,
        total_steps: int,
        scheduler=None,
        grad_clip: Optional[float] = None,
        progress: bool = True,
        distributed: bool = False,
        device: Optional[torch.device] = None,
        precision: str = "fp32",
        compile: bool = False,
        check_every: Optional[int] = None,
        allow_slow_precision: bool = False,
        allow_cpu_compile: bool = False,
    ):
        if int(total_steps) < 0:
            raise ValueError(f"total_steps must be >= 0, got {total_steps!r}")
        if precision not in ("fp32", "bf16"):
            raise ValueError(f"precision must be 'fp32' or 'bf16', got {precision!r}")
        from ..devices import check_precision_speed

        check_precision_speed(precision, device if device is not None else "cpu", allow_slow=allow_slow_precision)
        from ..devices import check_compile

        check_compile(compile, device if device is not None else "cpu", allow=allow_cpu_compile)
        self.device = None if device is None else torch.device(device)
        self.precision = precision
        self.compile = bool(compile)
        self._compiled: List[torch.nn.Module] = []
        self._compile_pending = False  # the next forward is the first compiled one
        on_cpu = self.device is None or self.device.type == "cpu"
        self.check_every = int(check_every) if check_every else (1 if on_cpu else 50)
        self._finite: List[torch.Tensor] = []  # deferred non-finite flags of steps _finite_from, ...
        self._finite_from = 0
        self.corrupted_at: Optional[int] = None
        self.loss_module = loss_module
        self.replay_buffer = replay_buffer
        self._optimizer = optimizer
        self.scheduler = scheduler
        self.total_steps = int(total_steps)
        self.grad_clip = grad_clip
        self.progress = progress
        self.distributed = distributed
        self._ddp = None
        self._ddp_for = None
        self.step = 0
        self.stage = "main"
        self.interrupted = False
        self._ops: Dict[str, List] = {s: [] for s in STAGES}
        self._hooks: List = []  # objects with state_dict / load_state_dict / on_load
        self._last_logs: Dict = {}
        self._step_logs: Optional[StepLogs] = None
        self._bar = None
        self._t0, self._s0 = 0.0, 0
        self._batches = _OfflineBatches(self)
        self._stepper = _UpdateStepper(self)
        #: the ``torchrl.trainers.Trainer`` that runs the steps
        self.loop = _TorchRLLoop(
            collector=self._batches, total_frames=self.total_steps, frame_skip=1, optim_steps_per_batch=1,
            loss_module=loss_module, optimizer=optimizer, optimization_stepper=self._stepper, progress_bar=False,
            log_interval=0, auto_log_optim_steps=False,
        )
        self._optim_batch: Optional[TensorDictBase] = None
        # first at their stages: the step's whole batch, and the package's post_step ops
        self.loop.register_op("process_optim_batch", self._whole_batch)
        self.loop.register_op("post_steps", self._end_of_step)

    @property
    def last_logs(self) -> Dict[str, float]:
        """The scalars of the last step, as Python floats (reading them syncs the device)."""
        logs = self._last_logs
        return logs.to_dict() if isinstance(logs, StepLogs) else dict(logs)

    @last_logs.setter
    def last_logs(self, logs) -> None:
        self._last_logs = logs

    # -- hooks ----------------------------------------------------------------------------
    def register_op(self, stage: str, op: Callable) -> None:
        """Register ``op`` at ``stage``: one of :data:`STAGES` (``op(trainer, ...)``), or of
        :data:`TORCHRL_STAGES` with TorchRL's signature (see the module's docstring)."""
        if stage in self._ops and not (stage == "post_optim" and _takes_no_argument(op)):
            self._ops[stage].append(op)
        elif stage in TORCHRL_STAGES:
            self.loop.register_op(stage, op)
        elif stage in ("optimizer", "process_loss"):  # TorchRL's default step, which the package's replaces
            raise ValueError(
                f"stage {stage!r} belongs to TorchRL's default optimisation step, which OfflineTrainer replaces with "
                "its own (loss, backward, clip, optimiser and scheduler steps): give the optimiser as "
                "OfflineTrainer(optimizer=...), a scheduler as scheduler= or LRSchedulerHook, and read the loss at "
                "the package's 'post_loss' stage (op(trainer, loss_td))"
            )
        else:
            raise ValueError(f"unknown stage {stage!r}; stages: {STAGES}, and TorchRL's {TORCHRL_STAGES}")

    def register_module(self, name: str, module) -> None:
        """TorchRL's ``Trainer.register_module``: ``module``'s state is checkpointed with the trainer."""
        self.loop.register_module(name, module)

    def register_hook(self, hook) -> None:
        """Register a hook object: ``hook.register(trainer)`` registers its ops."""
        hook.register(self)
        self._hooks.append(hook)

    def _fire(self, stage, *args):
        for op in self._ops[stage]:
            op(*args)

    # -- what TorchRL's hooks read of their trainer: the loop's ----------------------------
    @property
    def optimizer(self) -> torch.optim.Optimizer:
        return self._optimizer

    @optimizer.setter
    def optimizer(self, optimizer: torch.optim.Optimizer) -> None:
        self._optimizer = optimizer
        self.loop.optimizer = optimizer  # a hook that replaces it (freeze-trunk) replaces it in the loop too

    @property
    def logger(self):
        """A TorchRL logger for the TorchRL hooks' ``*_log`` ops (``None``: kept in ``_log_dict`` only)."""
        return self.loop.logger

    @logger.setter
    def logger(self, logger) -> None:
        self.loop.logger = logger

    @property
    def _log_dict(self) -> Dict[str, list]:
        return self.loop._log_dict

    def _log(self, log_pbar: bool = False, **kwargs) -> None:
        self.loop._log(log_pbar=log_pbar, **kwargs)

    @property
    def _stop_training(self) -> bool:
        return self.loop._stop_training

    def request_stop(self, reason: Optional[str] = None) -> None:
        """End training after the current step (TorchRL's ``Trainer.request_stop``)."""
        self.loop.request_stop(reason)

    @property
    def _optim_count(self) -> int:
        return self.loop._optim_count

    @property
    def collected_frames(self) -> int:
        """Offline, a step is a collected batch: the batches drawn (TorchRL hooks count frames)."""
        return self.loop.collected_frames

    def _torchrl_modules(self) -> Dict[str, object]:
        return {k: m for k, m in self.loop._modules.items() if m is not self._stepper}

    # -- one step -------------------------------------------------------------------------
    def optim_step(self) -> StepLogs:
        """One step outside the loop: :meth:`next_batch`, then :meth:`update` on it (the
        package's ops fire, TorchRL's hooks do not: they run in :meth:`train`)."""
        return self.update(self.next_batch())

    def next_batch(self) -> TensorDictBase:
        """The step's batch: the ``pre_step`` ops, a sample of the buffer, the ``batch_process`` ops."""
        self._fire("pre_step", self)
        batch = self.replay_buffer.sample()
        for op in self._ops["batch_process"]:
            batch = op(batch)
        return batch

    def update(self, batch: TensorDictBase) -> StepLogs:
        """One optimisation step on ``batch``: loss, backward, clip, optimiser and scheduler steps,
        then the ``post_optim`` ops; returns the step's scalars."""
        if self.device is not None and batch.device != self.device:
            batch = batch.to(self.device, non_blocking=True)
        self.loss_module.train()
        loss_td = self._loss(batch)
        loss = sum_losses(loss_td)
        self._check_finite(loss)
        self._fire("post_loss", self, loss_td)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        logs = StepLogs((k, v.detach()) for k, v in loss_td.items() if isinstance(k, str) and v.numel() == 1)
        if self.grad_clip:
            params = [p for g in self.optimizer.param_groups for p in g["params"]]
            logs["grad_norm"] = torch.nn.utils.clip_grad_norm_(params, self.grad_clip).detach()
        self.optimizer.step()
        if self.scheduler is not None:
            self.scheduler.step()
        logs["loss"] = loss.detach()  # the total (overrides a "loss" entry: the same value then)
        logs["lr"] = self.optimizer.param_groups[0]["lr"]
        self.step += 1
        self._fire("post_optim", self)
        return logs

    def _loss(self, batch):
        from ..devices import autocast

        device = self.device or batch.device or torch.device("cpu")
        with autocast(device, self.precision):
            if not self._compile_pending:
                return self._forward_module()(batch)
            self._compile_pending = False
            try:  # the first compiled call: compilation happens (and may fail) here
                return self._forward_module()(batch)
            except Exception as err:  # noqa: BLE001 - any compiler failure falls back to eager
                import warnings

                warnings.warn(
                    f"torch.compile failed ({type(err).__name__}: {str(err).splitlines()[0][:300]}); "
                    "training continues eagerly",
                    stacklevel=3,
                )
                self._uncompile()
                return self._forward_module()(batch)

    def _check_finite(self, loss: torch.Tensor) -> None:
        if self.check_every <= 1:
            if not torch.isfinite(loss):
                raise FloatingPointError(f"non-finite loss {float(loss)} at step {self.step}")
            return
        if not self._finite:
            self._finite_from = self.step
        self._finite.append(torch.isfinite(loss.detach()))
        if len(self._finite) >= self.check_every:
            self.flush_checks()

    def flush_checks(self) -> None:
        """Read the deferred non-finite checks now (raises ``FloatingPointError``)."""
        if not self._finite:
            return
        flags = torch.stack(self._finite)
        self._finite = []
        if not bool(flags.all()):
            bad = self._finite_from + int((~flags).nonzero()[0, 0])
            self.corrupted_at = bad
            raise FloatingPointError(
                f"non-finite loss at step {bad} (checked every {self.check_every} steps: the "
                f"updates of steps {bad}..{self.step - 1} used it; no checkpoint is written after it)"
            )

    def _compile_modules(self) -> None:
        if not self.compile or self._compiled:
            return
        for module in _all_modules(self.loss_module):
            if getattr(module, "_defog_compilable", False):
                module.compile(dynamic=False)
                self._compiled.append(module)
        self._compile_pending = bool(self._compiled)

    def _uncompile(self) -> None:
        for module in self._compiled:
            module._compiled_call_impl = None  # back to eager (nn.Module.compile's hook)
        self._compiled = []
        self._compile_pending = False

    def _forward_module(self):
        if not self.distributed:
            return self.loss_module
        if self._ddp is None or self._ddp_for is not self.optimizer:
            from torch.nn.parallel import DistributedDataParallel

            # static_graph: the set of used parameters is fixed within a stage (GPT-2's token
            # embedding is never used with inputs_embeds; OnlineDTLoss's temperature enters two
            # loss terms); the wrapper is rebuilt when the freeze-trunk switch changes the set.
            self._ddp = DistributedDataParallel(self.loss_module, static_graph=True)
            self._ddp_for = self.optimizer
        return self._ddp

    def train(self) -> None:
        """Run until ``total_steps`` in :attr:`loop`; Ctrl-C (or SIGTERM, under
        :func:`~torchrl_defog.interrupt.sigterm_as_interrupt`) ends the step under way, then fires
        the ``end`` hooks (which checkpoint) and returns."""
        if self.progress:
            from tqdm.auto import tqdm

            self._bar = tqdm(total=self.total_steps, initial=self.step, desc="train", dynamic_ncols=True)
        self._t0, self._s0 = time.perf_counter(), self.step
        loop = self.loop
        loop.total_frames = self.total_steps
        self._batches.count = loop.collected_frames = loop._optim_count = self.step  # a resumed run
        self._compile_modules()
        try:
            with stop_at_step_boundaries():
                loop.train()
            self.flush_checks()
        except KeyboardInterrupt:
            self.interrupted = True
        finally:
            if self._bar is not None:
                self._bar.close()
                self._bar = None
            self._uncompile()
            self._fire("end", self)

    def _whole_batch(self, collected: TensorDictBase) -> TensorDictBase:
        return self._optim_batch  # the collected batch is the same one, without its padding mask

    def _end_of_step(self) -> None:
        # the loop's first post_steps op: the step's scalars, the package's post_step ops, the bar
        logs = self._step_logs
        dt = time.perf_counter() - self._t0
        logs["steps_per_s"] = (self.step - self._s0) / dt if dt > 0 else math.nan
        self._last_logs = logs
        self._fire("post_step", self, logs)
        bar = self._bar
        if bar is not None:
            bar.update(1)
            if self.step % max(10, self.check_every) == 0 or self.step == self.total_steps:
                bar.set_postfix(stage=self.stage, loss=f"{logs['loss']:.4f}", it_s=f"{logs['steps_per_s']:.1f}",
                                refresh=False)

    def state_dict(self) -> dict:
        """The trainer's checkpoint state (see :mod:`._trainer_state`)."""
        return trainer_state(self)

    def load_state_dict(self, state: dict) -> None:
        """Resume from :meth:`state_dict`'s output (hooks re-establish their stage first)."""
        load_trainer_state(self, state)
