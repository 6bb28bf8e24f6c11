"""Train a DynamicsModel on an offline dataset and measure its open-loop error on held-out episodes.

:func:`train_dynamics` is the one stage that makes the predictor the predicted-frame agents use:
the dataset's episodes are split into training and held-out ones (by episode, so no held-out
transition is seen), the model is fitted with :class:`~torchrl_defog.objectives.DynamicsLoss` on
batches of the package's transition buffer (:func:`~torchrl_defog.data.make_transition_buffer`,
nothing dropped: the dataset's own transitions, so no pair crosses an episode end), and
:func:`open_loop_error` reports its k-step error (k = 1 ... ``horizon``) on the held-out episodes
next to the error of holding the first frame, which is what an agent without a predictor sees.
``defog dynamics`` runs it from the command line and writes the weights-only checkpoint.
"""
from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path
from typing import Optional

import torch
from tensordict import TensorDictBase

from ..configs.dynamics import DynamicsConfig
from ..data import TrajectoryIndex, make_transition_buffer
from ..errors import CheckpointError
from ..interrupt import raise_pending, stop_at_step_boundaries
from ..io import load_checkpoint, save_checkpoint
from ..modules.dynamics import DynamicsModel
from ..objectives.dynamics import DynamicsLoss

__all__ = ["DynamicsConfig", "train_dynamics", "open_loop_error", "split_episodes"]


def split_episodes(data: TensorDictBase, holdout: float, seed: int = 0):
    """``(train, held_out)``: the dataset split by whole episodes, ``holdout`` of them (at least
    one, and at least one left to train on) drawn with ``seed``."""
    index = TrajectoryIndex.from_data(data)
    n_traj = index.num_trajectories
    if n_traj < 2:
        raise ValueError(f"split_episodes: the dataset has {n_traj} episode(s); a held-out split needs at least 2")
    k = min(n_traj - 1, max(1, round(holdout * n_traj)))
    g = torch.Generator().manual_seed(int(seed))
    held = torch.zeros(n_traj, dtype=torch.bool)
    held[torch.randperm(n_traj, generator=g)[:k]] = True
    traj_id = index.traj_start.long().cumsum(0) - 1
    held_step = held[traj_id]
    return data[~held_step], data[held_step]


@torch.no_grad()
def open_loop_error(model: DynamicsModel, data: TensorDictBase, *, horizon: int = 20, max_windows: int = 4096,
                    seed: int = 0) -> dict:
    """The k-step open-loop error of ``model`` on ``data`` (held-out episodes), k = 1 ... ``horizon``.

    From windows of ``horizon`` steps inside one episode (at most ``max_windows``, drawn with
    ``seed``), the model is rolled from the window's first frame through its actions; the error
    of step k is the mean squared difference to the true frame k steps later, per feature in
    units of the dataset's standard deviation (the model's ``obs_scale``). ``"hold"`` is the same
    error for the first frame held, what an agent sees without a predictor.

    Returns:
        ``{"k": [1..horizon], "model": [...], "hold": [...], "windows": n}``.
    """
    index = TrajectoryIndex.from_data(data)
    n = index.num_transitions
    start = torch.arange(n)
    valid = start + horizon - 1 <= index.end_of
    starts = start[valid]
    if starts.numel() == 0:
        raise ValueError(f"open_loop_error: no episode of the data has {horizon} steps (horizon={horizon})")
    if starts.numel() > max_windows:
        g = torch.Generator().manual_seed(int(seed))
        starts = starts[torch.randperm(starts.numel(), generator=g)[:max_windows]].sort().values
    steps = starts.unsqueeze(1) + torch.arange(horizon)  # [W, H]
    device = model.obs_loc.device
    obs = data["observation"][starts].to(device).float()
    actions = data["action"][steps].to(device).float()
    target = data["next", "observation"][steps].to(device).float()
    pred = model.rollout(obs, actions)
    scale = model.obs_scale
    err_model = ((pred - target) / scale).pow(2).mean((0, 2))
    err_hold = ((obs.unsqueeze(1) - target) / scale).pow(2).mean((0, 2))
    return {"k": list(range(1, horizon + 1)), "model": [float(x) for x in err_model.cpu()],
            "hold": [float(x) for x in err_hold.cpu()], "windows": int(starts.numel())}


def train_dynamics(data: TensorDictBase, config: Optional[DynamicsConfig] = None, *, progress: bool = True,
                   device=None, log_every: int = 1000, checkpoint=None, save_every: int = 2000):
    """Train a :class:`~torchrl_defog.modules.DynamicsModel` on ``data`` (a flat TED dataset).

    Returns ``(model, report)``: the trained model (eval mode) and a plain-data report with the
    config, the final training loss, the one-step error on the held-out episodes during training
    (``"val_curve"``: ``[(step, mse)]``), the open-loop error (:func:`open_loop_error`), the
    sizes of the split and the CPU seconds it took.

    With ``checkpoint`` (a path), the stage is resumable: every ``save_every`` steps and when it
    is interrupted (Ctrl-C, SIGTERM: any ``KeyboardInterrupt``) it writes the model, the
    optimiser, the sampler and the RNG there (atomically, weights-only) and re-raises; a later
    call with the same path and config continues from it and ends with the same weights as an
    uninterrupted run. The file is removed when the stage finishes.

    Examples:
        >>> import tempfile
        >>> from torchrl_defog.data import load_dataset
        >>> from torchrl_defog.datasets import generate_dataset
        >>> from torchrl_defog.trainers.dynamics import DynamicsConfig, train_dynamics
        >>> data = load_dataset(generate_dataset("hopper", "random", steps=400, out=tempfile.mkdtemp()))
        >>> model, report = train_dynamics(data, DynamicsConfig(hidden=32, depth=2, steps=50, horizon=5),
        ...                                progress=False)
        >>> report["open_loop"]["k"]
        [1, 2, 3, 4, 5]
    """
    cfg = config or DynamicsConfig()
    c0, t0 = time.process_time(), time.perf_counter()
    torch.manual_seed(cfg.seed)
    train, held = split_episodes(data, cfg.holdout, cfg.seed)
    obs_dim, act_dim = int(data["observation"].shape[-1]), int(data["action"].shape[-1])
    model = DynamicsModel(obs_dim, act_dim, hidden=cfg.hidden, depth=cfg.depth, ensemble_size=cfg.ensemble_size,
                          predict_reward=cfg.predict_reward)
    reward = train.get(("next", "reward")) if cfg.predict_reward else None
    model.set_normalisation(train["observation"], train["next", "observation"], reward)
    device = torch.device(device or "cpu")
    model = model.to(device)
    rb = make_transition_buffer(train.select("observation", "action", "episode", ("next", "observation"),
                                             ("next", "reward"), ("next", "done"), strict=False),
                                batch_size=cfg.batch_size, seed=cfg.seed, device=device)
    loss_fn = DynamicsLoss(model)
    optim = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    held_dev = held.to(device)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=cfg.steps, desc="dynamics", unit="step", dynamic_ncols=True)
    curve, last, done, cpu_before = [], float("nan"), 0, 0.0
    state = _load_state(checkpoint, cfg)
    if state is not None:
        model.load_state_dict(state["model"])
        optim.load_state_dict(state["optim"])
        rb.sampler.load_state_dict(state["sampler"])
        torch.set_rng_state(state["rng"])
        curve, last, done, cpu_before = [tuple(x) for x in state["curve"]], state["last"], state["step"], state["cpu_s"]
        if bar is not None:
            bar.update(done)

    def save(step, sampler_state):
        if checkpoint is not None:
            save_checkpoint(checkpoint, {
                "kind": "torchrl_defog.dynamics_stage", "config": asdict(cfg), "step": step,
                "model": model.state_dict(), "optim": optim.state_dict(), "sampler": sampler_state,
                "rng": torch.get_rng_state(), "curve": [list(x) for x in curve], "last": last,
                "cpu_s": cpu_before + time.process_time() - c0})

    model.train()
    completed, current, before = done, done, None
    try:
        # Ctrl-C / SIGTERM wait for the end of the step under way (raised by raise_pending): a step
        # is never half applied, so the saved stage resumes to the run never stopped (a second
        # Ctrl-C raises at once: then the step in flight is redone)
        with stop_at_step_boundaries():
            for step in range(done + 1, cfg.steps + 1):
                raise_pending()
                current = step
                before = rb.sampler.state_dict() if checkpoint is not None else None  # this step's draw undone
                losses = loss_fn(rb.sample())
                loss = sum(losses.values())
                optim.zero_grad(set_to_none=True)
                loss.backward()
                optim.step()
                completed = step
                if step % log_every == 0 or step == cfg.steps:
                    last = float(loss.detach())
                    with torch.no_grad():
                        val = float(loss_fn(held_dev)["loss_dynamics"])
                    curve.append((step, val))
                    if bar is not None:
                        bar.set_postfix(loss=f"{last:.4f}", val=f"{val:.4f}")
                if bar is not None:
                    bar.update(1)
                if step % save_every == 0 and step < cfg.steps:
                    save(step, rb.sampler.state_dict())
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: keep the finished steps (the one in flight is redone)
        save(completed, before if completed < current else rb.sampler.state_dict())
        raise
    finally:
        if bar is not None:
            bar.close()
    model.eval()
    report = {
        "config": asdict(cfg), "train_loss": last, "val_curve": curve,
        "open_loop": open_loop_error(model, held, horizon=cfg.horizon, seed=cfg.seed),
        "train_transitions": int(train.shape[0]), "heldout_transitions": int(held.shape[0]),
        "cpu_s": round(cpu_before + time.process_time() - c0, 1), "wall_s": round(time.perf_counter() - t0, 1),
        "resumed_at": done or None,
    }
    if checkpoint is not None and Path(checkpoint).exists():
        Path(checkpoint).unlink()
    return model, report


def _load_state(checkpoint, cfg: DynamicsConfig):
    """The saved stage of ``checkpoint`` (``None`` without one); refused when its config differs."""
    if checkpoint is None or not Path(checkpoint).exists():
        return None
    state = load_checkpoint(checkpoint)
    if state.get("kind") != "torchrl_defog.dynamics_stage":
        raise CheckpointError(checkpoint, "is not a saved dynamics training stage")
    if state["config"] != asdict(cfg):
        diff = sorted(k for k in state["config"] if state["config"][k] != asdict(cfg).get(k))
        raise CheckpointError(checkpoint, f"was saved with another config (differs in {diff}); "
                                          "remove it to start over")
    return state
