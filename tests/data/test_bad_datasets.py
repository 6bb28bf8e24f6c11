"""Bad datasets fail at load time, with one line saying what is wrong, before any training step."""
import json
import shutil

import h5py
import numpy as np
import pytest

from torchrl_defog.configs import get_preset
from torchrl_defog.data.minari import load_dataset
from torchrl_defog.errors import DatasetError


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A small Hopper dataset (a few episodes of the medium policy)."""
    from torchrl_defog.datasets import generate_dataset

    return generate_dataset("hopper", "medium", steps=600, out=tmp_path_factory.mktemp("minari"))


def _h5(d):
    return h5py.File(d / "data" / "main_data.hdf5", "r+")


def _replace(f, key, arr):
    del f[key]
    f[key] = arr


def _meta(d, edit):
    p = d / "data" / "metadata.json"
    m = json.loads(p.read_text())
    edit(m)
    p.write_text(json.dumps(m))


def _widen_space(m, key="observation_space", extra=1):
    sp = json.loads(m[key])
    sp["shape"] = [sp["shape"][0] + extra]
    sp["low"] = sp["low"] + [-1.0] * extra
    sp["high"] = sp["high"] + [1.0] * extra
    m[key] = json.dumps(sp)


def _widen_data(d, key="observations"):
    with _h5(d) as f:
        for ep in f:
            x = f[f"{ep}/{key}"][:]
            _replace(f, f"{ep}/{key}", np.concatenate([x, x[:, :1]], 1))


def _corrupt(kind, d):
    hdf5 = d / "data" / "main_data.hdf5"
    if kind == "nan_observation":
        with _h5(d) as f:
            f["episode_1/observations"][5, 2] = np.nan
    elif kind == "inf_action":
        with _h5(d) as f:
            f["episode_0/actions"][7, 1] = np.inf
    elif kind == "nan_reward":
        with _h5(d) as f:
            f["episode_1/rewards"][3] = np.nan
    elif kind == "short_actions":
        with _h5(d) as f:
            _replace(f, "episode_0/actions", f["episode_0/actions"][:-3])
    elif kind == "short_observations":
        with _h5(d) as f:
            _replace(f, "episode_1/observations", f["episode_1/observations"][:-1])
    elif kind == "short_terminations":
        with _h5(d) as f:
            _replace(f, "episode_0/terminations", f["episode_0/terminations"][:-2])
    elif kind == "truncated_hdf5":
        data = hdf5.read_bytes()
        hdf5.write_bytes(data[: len(data) // 2])
    elif kind == "empty_hdf5":
        hdf5.write_bytes(b"")
    elif kind == "missing_hdf5":
        hdf5.unlink()
    elif kind == "garbage_hdf5":
        hdf5.write_bytes(np.random.default_rng(0).bytes(5000))
    elif kind == "bad_metadata_json":
        (d / "data" / "metadata.json").write_text('{"total_episodes": 3, "observation_')
    elif kind == "observation_wider_than_space":
        _widen_data(d)
    elif kind == "action_wider_than_space":
        _widen_data(d, "actions")
    elif kind == "metadata_counts_differ":
        _meta(d, lambda m: m.update(total_steps=700))
    elif kind == "episode_missing":
        with _h5(d) as f:
            del f[sorted(f)[-1]]
    return d


BAD = {
    "nan_observation": r"^dataset 'defog/hopper/medium-v0': episode 1 has a non-finite value in observations at step 5$",
    "inf_action": r"episode 0 has a non-finite value in actions at step 7$",
    "nan_reward": r"episode 1 has a non-finite value in rewards at step 3$",
    "short_actions": r"episode 0 has (\d+) observations and \d+ actions for \d+ rewards; expected \1 and",
    "short_observations": r"episode 1 has \d+ observations and \d+ actions for \d+ rewards; expected",
    "short_terminations": r"episode 0 has \d+ terminations and \d+ truncations for \d+ rewards",
    "truncated_hdf5": r"main_data\.hdf5: is truncated: \d+ of its \d+ bytes are there",
    "empty_hdf5": r"main_data\.hdf5: is empty \(0 bytes\)",
    "missing_hdf5": r"main_data\.hdf5: is missing: the dataset has its metadata but no data",
    "garbage_hdf5": r"main_data\.hdf5: cannot be read \(.*\): the file is corrupted or not a Minari dataset",
    "bad_metadata_json": r"metadata\.json: is not valid Minari metadata \(JSONDecodeError",
    "observation_wider_than_space": r"episode 0 has observations of shape \(12,\) but the dataset's observation "
                                    r"space is \(11,\)",
    "action_wider_than_space": r"episode 0 has actions of shape \(4,\) but the dataset's action space is \(3,\)",
    "episode_missing": r"main_data\.hdf5: has no episode \d+ although metadata\.json says \d+ episodes: the "
                       r"dataset is incomplete",
    "metadata_counts_differ": r"main_data\.hdf5: holds \d+ episodes and 600 steps but metadata\.json says \d+ and "
                              r"700: the dataset is incomplete",
}


@pytest.mark.parametrize("kind", sorted(BAD))
def test_bad_dataset_fails_at_load_time(kind, good, tmp_path):
    d = _corrupt(kind, shutil.copytree(good, tmp_path / "ds"))
    with pytest.raises(DatasetError, match=BAD[kind]) as info:
        load_dataset(d)
    assert "\n" not in str(info.value)


def test_spaces_that_do_not_match_the_env(good, tmp_path):
    # data and metadata agree (12 observation features) but Hopper observes 11
    d = shutil.copytree(good, tmp_path / "ds")
    _widen_data(d)
    _meta(d, _widen_space)
    assert load_dataset(d)["observation"].shape[-1] == 12  # consistent on its own
    with pytest.raises(DatasetError, match=r"does not match env 'Hopper-v5': observation shape \(12,\) in the "
                                           r"dataset, \(11,\) in the env"):
        load_dataset(d, env="hopper")


@pytest.mark.parametrize("kind", ["nan_observation", "truncated_hdf5", "short_actions", "env_mismatch"])
def test_training_stops_before_any_step(kind, good, tmp_path, monkeypatch, capsys):
    from torchrl_defog.cli import main as defog
    from torchrl_defog.trainers.trainer import OfflineTrainer

    d = shutil.copytree(good, tmp_path / "ds")
    if kind == "env_mismatch":
        _widen_data(d)
        _meta(d, _widen_space)
    else:
        _corrupt(kind, d)

    def no_step(self):
        raise AssertionError("a training step ran on a bad dataset")

    monkeypatch.setattr(OfflineTrainer, "next_batch", no_step)
    out = tmp_path / "run"
    rc = defog(["train", "--preset", "tiny", "--dataset", str(d), "--logger", "none", "--out", str(out),
                "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1, err
    pattern = r"does not match env 'Hopper-v5'" if kind == "env_mismatch" else BAD[kind].lstrip("^")
    import re

    assert re.search(pattern, err), err
    assert sorted(p.name for p in out.iterdir()) == []  # no checkpoint, no config, no lock left
    assert get_preset("tiny").env == "hopper"
