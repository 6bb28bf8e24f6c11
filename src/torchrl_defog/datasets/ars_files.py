"""ARS's files: the training checkpoint (atomic, exact resume) and the shipped policy file
(``datasets/policies/<env>.npz``: expert, medium and the medium-replay checkpoints)."""
from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np

from .ars_config import _RESUMABLE

__all__ = ["save_policies"]

_HIST_KEYS = ("M", "mean", "std", "timesteps", "seconds", "train_return", "length")
_EVAL_KEYS = ("iteration", "return", "timesteps", "seconds")


def _save_checkpoint(path: Path, cfg, rng, state, hist, evals, elapsed: float) -> None:
    m = state["moments"]
    arrays = {f"hist_{k}": np.asarray(v) for k, v in hist.items()}
    arrays |= {f"evals_{k}": np.asarray(v) for k, v in evals.items()}
    info = {"config": asdict(cfg), "rng": rng.bit_generator.state, "it": state["it"],
            "timesteps": state["timesteps"], "moments_n": m.n, "elapsed": elapsed}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, M=state["M"], moments_sum=m.sum, moments_sumsq=m.sumsq,
                 info=np.array(json.dumps(info)), **arrays)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _load_checkpoint(path: Path, cfg, rng, state, hist, evals) -> float:
    with np.load(path) as z:
        info = json.loads(str(z["info"]))
        saved = {k: v for k, v in info["config"].items() if k not in _RESUMABLE}
        want = {k: v for k, v in asdict(cfg).items() if k not in _RESUMABLE}
        diff = {k: (saved.get(k), v) for k, v in want.items() if saved.get(k) != v}
        if diff:
            raise ValueError(
                f"ARS checkpoint {path} was written by another run; differing settings "
                f"(checkpoint, requested): {diff}. Only {list(_RESUMABLE)} may change on resume."
            )
        rng.bit_generator.state = info["rng"]
        state["M"] = z["M"].copy()
        m = state["moments"]
        m.n, m.sum, m.sumsq = int(info["moments_n"]), z["moments_sum"].copy(), z["moments_sumsq"].copy()
        state["it"], state["timesteps"] = int(info["it"]), int(info["timesteps"])
        for k in hist:
            v = z[f"hist_{k}"]
            hist[k] = [x.copy() for x in v] if k in ("M", "mean", "std") else v.tolist()
        for k in evals:
            evals[k] = z[f"evals_{k}"].tolist()
        return float(info["elapsed"])


def save_policies(record: dict, sel: dict, path: Path, command: str) -> Path:
    """Write the shipped policy file: expert, medium, and the medium-replay checkpoints."""
    h = record["history"]
    e, m = sel["expert_iteration"], sel["medium_iteration"]
    meta = {
        "algorithm": "ARS V2-t (torchrl_defog.datasets.ars)",
        "command": command,
        "config": record["config"],
        **sel,
        "replay_episodes_per_iteration": 2 * record["config"]["n_directions"],
        "replay_noise": record["config"]["noise"],
        "replay_action_noise": float(record["config"].get("action_noise", 0.0)),
        "training_timesteps": int(h["timesteps"][-1]),
        "training_seconds": float(h["seconds"][-1]),
    }
    f32 = np.float32
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        path,
        expert_M=h["M"][e].astype(f32), expert_mean=h["mean"][e].astype(f32),
        expert_std=h["std"][e].astype(f32),
        medium_M=h["M"][m].astype(f32), medium_mean=h["mean"][m].astype(f32),
        medium_std=h["std"][m].astype(f32),
        # the policies rolled out by iterations 0 .. m-1 (before medium level was reached)
        replay_M=h["M"][:m].astype(f32), replay_mean=h["mean"][:m].astype(f32),
        replay_std=h["std"][:m].astype(f32), replay_length=h["length"][:m].astype(f32),
        replay_train_return=h["train_return"][:m].astype(f32),
        eval_iteration=record["evals"]["iteration"], eval_return=record["evals"]["return"],
        eval_timesteps=record["evals"]["timesteps"], eval_seconds=record["evals"]["seconds"],
        meta=np.array(json.dumps(meta)),
    )
    return path
