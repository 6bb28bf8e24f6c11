"""Load any Minari dataset into a flat TorchRL TED-format TensorDict.

TorchRL 0.15's ``MinariExperienceReplay`` converts local datasets into zero-filled memmaps, so
this loader reads the episodes through Minari itself and builds the TensorDict directly. It works
for the datasets made by :mod:`torchrl_defog.datasets` and for real Minari / D4RL ones on disk
(``download=True`` fetches a remote one with Minari first: :func:`download_dataset`, which checks
that the server can be reached before Minari's retries and fails in one line when it cannot).

Layout of the returned TensorDict (batch ``[N]``, one row per transition, trajectories stored
contiguously in dataset order):

==============================  ==========  =================================================
key                             dtype       shape / meaning
==============================  ==========  =================================================
``"observation"``               float32     ``[N, obs_dim]``
``"action"``                    float32     ``[N, act_dim]``
``"episode"``                   int64       ``[N]`` trajectory id ``0 .. E-1`` (dataset order)
``"timestep"``                  int64       ``[N, 1]`` step index within the trajectory
``"is_init"``                   bool        ``[N, 1]`` first step of a trajectory
``"return_to_go"``              float32     ``[N, 1]`` undiscounted ``sum_{t' >= t} r_t'``
``("next", "observation")``     float32     ``[N, obs_dim]``
``("next", "reward")``          float32     ``[N, 1]``
``("next", "terminated")``      bool        ``[N, 1]``
``("next", "truncated")``       bool        ``[N, 1]`` (also set on a trajectory's last step
                                                       when the file flags neither)
``("next", "done")``            bool        ``[N, 1]`` terminated or truncated
==============================  ==========  =================================================

The dataset's metadata (env id, level, seed, reference scores, spaces) comes from
:func:`dataset_info`, which returns a :class:`DatasetInfo`.
"""
from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from ..errors import DatasetError
from .minari_hub import DownloadError, datasets_root, download_dataset, minari_root_env

__all__ = [
    "DatasetError",
    "DatasetInfo",
    "DownloadError",
    "dataset_info",
    "datasets_root",
    "download_dataset",
    "minari_root_env",
    "load_dataset",
    "resolve_dataset_path",
    "check_env_compatible",
    "check_not_all_zero",
    "episode_returns",
]


def resolve_dataset_path(
    dataset_id_or_path: str | os.PathLike, *, root: str | os.PathLike | None = None,
    download: bool = False,
) -> Path:
    """The ``data`` directory of a Minari dataset given by id or by path.

    A path may name the dataset directory, its ``data`` directory or its ``main_data.hdf5``. An id
    is looked up under ``root`` (default ``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets``);
    with ``download=True`` a missing id is fetched from the Minari server into that root
    (:func:`download_dataset`; never for the ``defog/...`` ids, which ``defog collect`` makes).
    """
    p = Path(dataset_id_or_path).expanduser()
    candidates = [p] if p.is_absolute() else [p, datasets_root(root) / p]
    for c in candidates:
        if c.is_file() and c.name.startswith("main_data"):
            c = c.parent
        if (c / "data" / "metadata.json").is_file():
            return c / "data"
        if (c / "metadata.json").is_file():
            return c
    s = str(dataset_id_or_path)
    if download and not p.is_absolute() and not s.startswith("defog/"):
        download_dataset(s, root=root)
        return resolve_dataset_path(dataset_id_or_path, root=root)
    hint = ""
    if s.startswith("defog/"):
        parts = s.split("/")
        if len(parts) == 3:
            env, level = parts[1], parts[2].rsplit("-v", 1)[0]
            hint = f"; generate it with `defog collect --env {env} --level {level} --out DIR`"
    elif not p.is_absolute():
        hint = "; fetch it from the Minari server with `defog train --download` (Python: download=True)"
    raise FileNotFoundError(
        f"no Minari dataset {s!r} (looked in {', '.join(str(c) for c in candidates)}){hint}"
    )


@dataclass
class DatasetInfo:
    """Metadata of a Minari dataset (from its ``metadata.json``).

    ``level`` and ``seed`` are set for datasets made by :mod:`torchrl_defog.datasets` (their
    metadata lives under the ``"defog"`` key) and are ``None`` otherwise.
    """

    dataset_id: str
    path: Path
    env_id: str | None
    total_episodes: int
    total_steps: int
    observation_shape: tuple[int, ...]
    action_shape: tuple[int, ...]
    action_low: np.ndarray | None
    action_high: np.ndarray | None
    ref_min_score: float | None = None
    ref_max_score: float | None = None
    level: str | None = None
    seed: int | None = None
    metadata: dict[str, Any] = field(default_factory=dict, repr=False)

    def normalized_score(self, returns):
        """``100 * (R - ref_min) / (ref_max - ref_min)`` with the dataset's reference scores."""
        if self.ref_min_score is None or self.ref_max_score is None:
            raise ValueError(f"dataset {self.dataset_id!r} has no ref_min_score/ref_max_score")
        return 100.0 * (returns - self.ref_min_score) / (self.ref_max_score - self.ref_min_score)


def _box(space_json: str | None):
    if space_json is None:
        return None, None, None
    d = json.loads(space_json) if isinstance(space_json, str) else space_json
    if d.get("type") != "Box":
        return None, None, d.get("type")
    shape = tuple(d["shape"])
    return shape, np.asarray(d["low"], np.float64), np.asarray(d["high"], np.float64)


def dataset_info(
    dataset_id_or_path: str | os.PathLike, *, root: str | os.PathLike | None = None
) -> DatasetInfo:
    """Read a dataset's metadata without loading its data."""
    data = resolve_dataset_path(dataset_id_or_path, root=root)
    meta_path = data / "metadata.json"
    try:
        meta = json.loads(meta_path.read_text())
        if not isinstance(meta, dict):
            raise ValueError(f"a JSON {type(meta).__name__}, not an object")
        obs_shape, _, obs_kind = _box(meta.get("observation_space"))
        act_shape, act_low, act_high = _box(meta.get("action_space"))
    except (ValueError, TypeError, KeyError, AttributeError, UnicodeDecodeError) as err:
        raise DatasetError(meta_path, f"is not valid Minari metadata ({type(err).__name__}: {err}); the "
                                      "dataset is damaged: collect or download it again") from None
    if obs_shape is None or act_shape is None:
        raise NotImplementedError(
            f"dataset {meta.get('dataset_id')!r}: only Box observation and action spaces are "
            f"supported, got observation {obs_kind!r} / action "
            f"{json.loads(meta['action_space']).get('type') if meta.get('action_space') else None!r}"
        )
    env_id = None
    if meta.get("env_spec"):
        spec = meta["env_spec"]
        env_id = (json.loads(spec) if isinstance(spec, str) else spec).get("id")
    defog = meta.get("defog", {})
    return DatasetInfo(
        dataset_id=meta.get("dataset_id", str(dataset_id_or_path)),
        path=data.parent,
        env_id=env_id,
        total_episodes=int(meta.get("total_episodes", 0)),
        total_steps=int(meta.get("total_steps", 0)),
        observation_shape=obs_shape,
        action_shape=act_shape,
        action_low=act_low,
        action_high=act_high,
        ref_min_score=meta.get("ref_min_score"),
        ref_max_score=meta.get("ref_max_score"),
        level=defog.get("level"),
        seed=defog.get("seed"),
        metadata=meta,
    )


def check_env_compatible(info: DatasetInfo, env) -> None:
    """Raise if the dataset's observation/action shapes differ from ``env``'s.

    ``env`` is a gymnasium env, a gymnasium id, or a short name known to
    :mod:`torchrl_defog.datasets` (``"hopper"``).
    """
    import gymnasium as gym

    if isinstance(env, str):
        from ..envs.registry import ENVS

        env_id = ENVS[env.lower()].env_id if env.lower() in ENVS else env
        env = gym.make(env_id, disable_env_checker=True)
    name = env.spec.id if env.spec is not None else type(env).__name__
    for what, ds_shape, space in (
        ("observation", info.observation_shape, env.observation_space),
        ("action", info.action_shape, env.action_space),
    ):
        if tuple(space.shape) != tuple(ds_shape):
            raise DatasetError(
                None, f"dataset {info.dataset_id!r} does not match env {name!r}: {what} shape "
                f"{tuple(ds_shape)} in the dataset, {tuple(space.shape)} in the env"
            )


def check_not_all_zero(td: TensorDict, source: str = "dataset") -> TensorDict:
    """Raise if observations or actions read back as all zeros (TorchRL 0.15's Minari bug)."""
    for key in ("observation", "action"):
        if key in td.keys() and td.numel() and not bool(td[key].ne(0).any()):
            raise RuntimeError(
                f"{source}: every value of {key!r} reads back as 0 over {td.numel()} "
                "transitions; the data were not converted (TorchRL 0.15 MinariExperienceReplay "
                "writes zero-filled memmaps for local datasets). Load the dataset with "
                "torchrl_defog.data.minari.load_dataset instead."
            )
    return td


def _data_file(data: Path, info: DatasetInfo) -> Path | None:
    """The dataset's ``main_data.hdf5`` (``None`` for another Minari format), checked to exist."""
    if info.metadata.get("data_format", "hdf5") != "hdf5":
        return None
    f = data / "main_data.hdf5"
    if not f.is_file():
        raise DatasetError(f, "is missing: the dataset has its metadata but no data (an interrupted copy?)")
    if f.stat().st_size == 0:
        raise DatasetError(f, "is empty (0 bytes): collect or download the dataset again")
    return f


def _read_error(f: Path, err: Exception, episode: int | None = None) -> DatasetError:
    text = str(err)
    first = next((ln.strip() for ln in text.splitlines() if ln.strip()), type(err).__name__)
    m = re.search(r"truncated file: eof = (\d+).*?stored_eof = (\d+)", text)
    if m:
        return DatasetError(f, f"is truncated: {m.group(1)} of its {m.group(2)} bytes are there (an interrupted "
                               "copy or download?); collect or download the dataset again")
    where = "" if episode is None else f" at episode {episode}"
    return DatasetError(f, f"cannot be read{where} ({type(err).__name__}: {first}): the file is corrupted or "
                           "not a Minari dataset")


def _as_array(x, what: str, ep_id) -> np.ndarray:
    if isinstance(x, dict):
        raise NotImplementedError(
            f"episode {ep_id}: {what} is a dict space; only Box spaces are supported"
        )
    return np.asarray(x)


def load_dataset(
    dataset_id_or_path: str | os.PathLike,
    *,
    root: str | os.PathLike | None = None,
    env=None,
    download: bool = False,
) -> TensorDict:
    """Load a Minari dataset as a flat TED TensorDict (layout in the module docstring).

    Args:
        dataset_id_or_path: a Minari id (``"defog/hopper/medium-v0"``, ``"mujoco/hopper/expert-v0"``)
            or a path to the dataset directory, its ``data`` directory or ``main_data.hdf5``.
        root: where ids are looked up (default ``$MINARI_DATASETS_PATH``, else Minari's default).
        env: optional env (gymnasium env, id or short name) whose spaces the data must match.
        download: fetch a missing id from the Minari server.

    Raises:
        FileNotFoundError: no such dataset.
        torchrl_defog.errors.DatasetError: (a ``ValueError``, one line) damaged ``metadata.json``,
            a missing, empty, truncated or unreadable ``main_data.hdf5``, empty episodes,
            non-finite observations / actions / rewards, inconsistent lengths, observations or
            actions whose shape is not the dataset's space, episode / step counts that differ
            from the metadata, or spaces that do not match ``env``. All of it is checked here,
            before any training step.

    Examples:
        >>> import tempfile
        >>> from torchrl_defog.datasets import generate_dataset
        >>> path = generate_dataset("hopper", "random", steps=40, out=tempfile.mkdtemp())
        >>> td = load_dataset(path)
        >>> td["observation"].shape, td["return_to_go"].shape, td["next", "done"].dtype
        (torch.Size([40, 11]), torch.Size([40, 1]), torch.bool)
    """
    import minari

    data = resolve_dataset_path(dataset_id_or_path, root=root, download=download)
    info = dataset_info(data)
    if env is not None:
        check_env_compatible(info, env)
    name = f"dataset {info.dataset_id!r}"
    hdf5 = _data_file(data, info)
    try:
        ds = minari.MinariDataset(data)
        episodes = ds.iterate_episodes()
    except DatasetError:
        raise
    except Exception as err:  # h5py / minari: OSError, ValueError, KeyError, ...
        raise _read_error(hdf5 or data, err) from None
    obs, nobs, act, rew, term, trunc, ep_ids, tsteps, rtg = ([] for _ in range(9))
    e = -1
    while True:
        try:
            ep = next(episodes)
        except StopIteration:
            break
        except DatasetError:
            raise
        except KeyError as err:
            if "doesn't exist" not in str(err):
                raise _read_error(hdf5 or data, err, episode=e + 1 if e >= 0 else None) from None
            raise DatasetError(
                hdf5 or data, f"has no episode {e + 1} although metadata.json says {info.total_episodes} "
                "episodes: the dataset is incomplete or was changed"
            ) from None
        except Exception as err:
            raise _read_error(hdf5 or data, err, episode=e + 1 if e >= 0 else None) from None
        e += 1
        o = _as_array(ep.observations, "observations", ep.id)
        a = _as_array(ep.actions, "actions", ep.id)
        r = np.asarray(ep.rewards, np.float64).reshape(-1)
        n = len(r)
        if n == 0:
            raise DatasetError(None, f"{name}: episode {ep.id} is empty (0 steps)")
        if len(o) != n + 1 or len(a) != n:
            raise DatasetError(
                None, f"{name}: episode {ep.id} has {len(o)} observations and "
                f"{len(a)} actions for {n} rewards; expected {n + 1} and {n}"
            )
        for what, arr, space in (("observations", o, info.observation_shape), ("actions", a, info.action_shape)):
            if tuple(arr.shape[1:]) != tuple(space):
                raise DatasetError(
                    None, f"{name}: episode {ep.id} has {what} of shape {tuple(arr.shape[1:])} but the "
                    f"dataset's {what[:-1]} space is {tuple(space)} (metadata.json)"
                )
        for what, arr in (("observations", o), ("actions", a), ("rewards", r)):
            if not np.all(np.isfinite(arr)):
                bad = int(np.flatnonzero(~np.isfinite(arr).reshape(len(arr), -1).all(1))[0])
                raise DatasetError(
                    None, f"{name}: episode {ep.id} has a non-finite value in {what} at step {bad}"
                )
        te = np.asarray(ep.terminations, bool).reshape(-1).copy()
        tr = np.asarray(ep.truncations, bool).reshape(-1).copy()
        if len(te) != n or len(tr) != n:
            raise DatasetError(
                None, f"{name}: episode {ep.id} has {len(te)} terminations and {len(tr)} truncations for "
                f"{n} rewards; expected {n} of each"
            )
        if not (te[-1] or tr[-1]):
            tr[-1] = True  # the trajectory ends here in the data
        obs.append(o[:-1].reshape(n, -1))
        nobs.append(o[1:].reshape(n, -1))
        act.append(a.reshape(n, -1))
        rew.append(r)
        term.append(te)
        trunc.append(tr)
        ep_ids.append(np.full(n, e, np.int64))
        tsteps.append(np.arange(n, dtype=np.int64))
        rtg.append(np.cumsum(r[::-1])[::-1])
    if not obs:
        raise DatasetError(None, f"{name} holds no episodes")
    n_steps = sum(len(r) for r in rew)
    meta = info.metadata
    if (meta.get("total_steps") not in (None, n_steps)) or (meta.get("total_episodes") not in (None, len(obs))):
        raise DatasetError(
            hdf5 or data, f"holds {len(obs)} episodes and {n_steps} steps but metadata.json says "
            f"{meta.get('total_episodes')} and {meta.get('total_steps')}: the dataset is incomplete or was changed"
        )

    def f32(xs):
        return torch.from_numpy(np.concatenate(xs).astype(np.float32))

    def col(xs, dtype=None):
        x = torch.from_numpy(np.concatenate(xs))
        return (x if dtype is None else x.to(dtype)).unsqueeze(-1)

    timestep = col(tsteps)
    terminated, truncated = col(term), col(trunc)
    n_total = timestep.shape[0]
    td = TensorDict(
        {
            "observation": f32(obs),
            "action": f32(act),
            "episode": torch.from_numpy(np.concatenate(ep_ids)),
            "timestep": timestep,
            "is_init": timestep == 0,
            "return_to_go": f32(rtg).unsqueeze(-1),
            "next": {
                "observation": f32(nobs),
                "reward": f32(rew).unsqueeze(-1),
                "terminated": terminated,
                "truncated": truncated,
                "done": terminated | truncated,
            },
        },
        batch_size=[n_total],
    )
    return check_not_all_zero(td, f"dataset {info.dataset_id!r}")


def episode_returns(td: TensorDict) -> torch.Tensor:
    """Undiscounted return of every trajectory, in float64, indexed by ``"episode"``."""
    ep = td["episode"]
    n = int(ep.max()) + 1 if ep.numel() else 0
    r = td["next", "reward"].reshape(-1).to(torch.float64)
    return torch.zeros(n, dtype=torch.float64).index_add_(0, ep, r)
