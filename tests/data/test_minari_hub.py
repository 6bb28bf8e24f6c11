"""Minari hub datasets as input: a dataset made by Minari's own API in the hub's layout and naming
(``mujoco/hopper/medium-v0``, reference returns set as the hub sets them) is read exactly, and
``download=True`` / ``--download`` fail in one line, at once, when the server cannot be reached.

No test touches the network: ``socket.create_connection`` (the connectivity check) and
``minari.download_dataset`` are replaced by functions that fail or succeed instantly.
"""
import time
import warnings

import numpy as np
import pytest
import torch

from torchrl_defog.data import DatasetStats
from torchrl_defog.data import minari_hub as loader
from torchrl_defog.data.minari import DownloadError, dataset_info, load_dataset, resolve_dataset_path

httpx2 = pytest.importorskip("httpx2")  # huggingface_hub's HTTP client (Minari's default remote)

HUB_ID = "mujoco/hopper/medium-v0"
#: not D4RL's Hopper pair, so a test can tell the dataset's reference returns from the built-in ones
HUB_REFS = (-1.5, 3000.0)


def hub_episodes(seed=0, lengths=(60, 45, 80, 30)):
    """Episodes shaped like the hub's Hopper ones: float64 observations, float32 actions in
    [-1, 1], float64 rewards; the last one cut (truncated), the others terminated."""
    rng = np.random.default_rng(seed)
    eps = []
    for i, n in enumerate(lengths):
        last = i == len(lengths) - 1
        eps.append(dict(
            id=i, seed=seed + i,
            observations=1.25 + 0.1 * rng.standard_normal((n + 1, 11)),
            actions=rng.uniform(-1, 1, (n, 3)).astype(np.float32),
            rewards=1.0 + 0.5 * rng.standard_normal(n),
            terminations=np.r_[np.zeros(n - 1, bool), [not last]],
            truncations=np.r_[np.zeros(n - 1, bool), [last]],
        ))
    return eps


def write_hub_dataset(root, dataset_id=HUB_ID, refs=HUB_REFS, env_id="Hopper-v5", seed=0):
    """Write ``dataset_id`` under ``root`` with Minari 0.5's ``create_dataset_from_buffers`` (no jax,
    unlike ``DataCollector``), as the hub's datasets are laid out: ``<root>/mujoco/hopper/medium-v0/
    data/{main_data.hdf5,metadata.json}`` and the namespaces' ``namespace_metadata.json``.
    ``refs=None``: a dataset without reference returns. Returns ``(path, episodes)``."""
    import minari
    from minari.data_collector import EpisodeBuffer

    eps = hub_episodes(seed)
    lo, hi = (None, None) if refs is None else refs
    with loader.minari_root_env(root), warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # code_permalink, author, ...
        minari.create_dataset_from_buffers(
            dataset_id, [EpisodeBuffer(**e) for e in eps], env=env_id, algorithm_name="SAC",
            ref_min_score=lo, ref_max_score=hi, data_format="hdf5",
        )
    return root / dataset_id, eps


@pytest.fixture
def hub(tmp_path):
    return write_hub_dataset(tmp_path)


def test_hub_layout_is_minaris(hub, tmp_path):
    path, _ = hub
    assert (path / "data" / "main_data.hdf5").is_file()
    assert (tmp_path / "mujoco" / "namespace_metadata.json").is_file()
    assert resolve_dataset_path(HUB_ID, root=tmp_path) == path / "data"
    info = dataset_info(HUB_ID, root=tmp_path)
    assert info.dataset_id == HUB_ID and info.env_id == "Hopper-v5"
    assert (info.ref_min_score, info.ref_max_score) == HUB_REFS
    assert info.level is None and info.total_episodes == 4 and info.total_steps == 215


def test_loader_reads_exactly_what_was_written(hub, tmp_path, monkeypatch):
    _, eps = hub
    td = load_dataset(HUB_ID, root=tmp_path, env="hopper")

    def cat(key, sl=slice(None)):
        return np.concatenate([e[key][sl] for e in eps])

    assert torch.equal(td["observation"], torch.from_numpy(cat("observations", slice(None, -1))).float())
    assert torch.equal(td["next", "observation"], torch.from_numpy(cat("observations", slice(1, None))).float())
    assert torch.equal(td["action"], torch.from_numpy(cat("actions")))
    assert torch.equal(td["next", "reward"].squeeze(-1), torch.from_numpy(cat("rewards")).float())
    assert torch.equal(td["next", "terminated"].squeeze(-1), torch.from_numpy(cat("terminations")))
    assert torch.equal(td["next", "truncated"].squeeze(-1), torch.from_numpy(cat("truncations")))
    assert td["episode"].tolist() == [i for i, e in enumerate(eps) for _ in e["rewards"]]
    assert td["timestep"].squeeze(-1).tolist() == [t for e in eps for t in range(len(e["rewards"]))]
    rtg = np.concatenate([np.cumsum(e["rewards"][::-1])[::-1] for e in eps])
    assert torch.equal(td["return_to_go"].squeeze(-1), torch.from_numpy(rtg).float())
    # the same through $MINARI_DATASETS_PATH, Minari's own rule
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    assert (load_dataset(HUB_ID) == td).all()
    stats = DatasetStats.from_dataset(td, info=dataset_info(HUB_ID))
    assert stats.action_low.tolist() == [-1.0] * 3 and stats.num_episodes == 4


def test_missing_hub_id_names_the_flag(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"no Minari dataset 'mujoco/hopper/medium-v0'.*defog train --download"):
        load_dataset(HUB_ID, root=tmp_path)


# -- download ------------------------------------------------------------------------------------
class _Socket:
    def close(self):
        pass


@pytest.fixture
def reachable(monkeypatch):
    """The connectivity check succeeds (no socket is opened)."""
    monkeypatch.setattr(loader.socket, "create_connection", lambda *a, **k: _Socket())


@pytest.fixture
def offline(monkeypatch):
    """No network, as here: the name does not resolve; Minari must not even be called."""
    def refuse(*a, **k):
        raise loader.socket.gaierror(-2, "Name or service not known")

    def never(*a, **k):
        raise AssertionError("minari.download_dataset called although the server is unreachable")

    monkeypatch.setattr(loader.socket, "create_connection", refuse)
    monkeypatch.setattr("minari.download_dataset", never)


def _connect_error(*a, **k):
    raise httpx2.ConnectError("[Errno -2] Name or service not known")


def test_offline_fails_at_once_in_one_line(tmp_path, offline):
    t0 = time.perf_counter()
    with pytest.raises(DownloadError) as err:
        load_dataset(HUB_ID, root=tmp_path, download=True)
    assert time.perf_counter() - t0 < 1.0
    msg = str(err.value)
    assert "\n" not in msg and isinstance(err.value, ConnectionError)
    assert msg.startswith("cannot download 'mujoco/hopper/medium-v0': no connection to the Minari server")
    assert "huggingface.co:443" in msg and f"minari download {HUB_ID}" in msg


def test_connection_error_during_download(tmp_path, reachable, monkeypatch):
    def partial_then_fail(dataset_id):  # as snapshot_download dying half-way
        (loader.datasets_root() / dataset_id / "data").mkdir(parents=True)
        _connect_error()

    monkeypatch.setattr("minari.download_dataset", partial_then_fail)
    t0 = time.perf_counter()
    with pytest.raises(DownloadError, match=r"the connection to the Minari server failed \(ConnectError: \[Errno -2\]"):
        resolve_dataset_path(HUB_ID, root=tmp_path, download=True)
    assert time.perf_counter() - t0 < 1.0
    assert not (tmp_path / HUB_ID).exists()  # the partial dataset is removed


def test_download_writes_under_the_root(tmp_path, reachable, monkeypatch):
    calls = []

    def fake_download(dataset_id):  # Minari writes under $MINARI_DATASETS_PATH
        calls.append(dataset_id)
        write_hub_dataset(loader.datasets_root(), dataset_id)

    monkeypatch.setattr("minari.download_dataset", fake_download)
    assert resolve_dataset_path(HUB_ID, root=tmp_path, download=True) == tmp_path / HUB_ID / "data"
    assert resolve_dataset_path(HUB_ID, root=tmp_path, download=True) == tmp_path / HUB_ID / "data"
    assert calls == [HUB_ID]  # there the second time: not fetched again
    assert load_dataset(HUB_ID, root=tmp_path).batch_size == (215,)


def test_not_on_the_server(tmp_path, reachable, monkeypatch):
    def no_such(dataset_id):
        raise ValueError("Couldn't find any version for dataset mujoco/hopper/medum in the remote Farama server.")

    monkeypatch.setattr("minari.download_dataset", no_such)
    with pytest.raises(FileNotFoundError, match="no Minari dataset 'mujoco/hopper/medum-v0' on the server"):
        resolve_dataset_path("mujoco/hopper/medum-v0", root=tmp_path, download=True)


def test_defog_ids_are_never_downloaded(tmp_path, offline):
    with pytest.raises(FileNotFoundError, match="defog collect --env hopper --level medium"):
        resolve_dataset_path("defog/hopper/medium-v0", root=tmp_path, download=True)


def test_proxy_is_what_the_check_connects_to(monkeypatch):
    monkeypatch.delenv("MINARI_REMOTE", raising=False)
    monkeypatch.delenv("HF_ENDPOINT", raising=False)
    for var in ("https_proxy", "HTTPS_PROXY", "no_proxy", "NO_PROXY"):
        monkeypatch.delenv(var, raising=False)
    assert loader._remote_endpoint() == ("huggingface.co", 443, "huggingface.co")
    monkeypatch.setenv("HTTPS_PROXY", "http://proxy.local:3128")
    assert loader._remote_endpoint() == ("proxy.local", 3128, "proxy for huggingface.co")
    monkeypatch.setenv("MINARI_REMOTE", "gcp://minari-datasets")
    assert loader._remote_endpoint()[2] == "proxy for storage.googleapis.com"
    monkeypatch.setenv("MINARI_REMOTE", "s3://elsewhere")
    assert loader._remote_endpoint() is None


# -- the command line ----------------------------------------------------------------------------
def test_train_download_offline_is_one_line_exit_2(tmp_path, reachable, monkeypatch, capsys):
    from torchrl_defog.cli import main

    monkeypatch.setattr("minari.download_dataset", _connect_error)
    t0 = time.perf_counter()
    rc = main(["train", "--preset", "tiny", "--dataset", HUB_ID, "--dataset-root", str(tmp_path / "data"),
               "--download", "--out", str(tmp_path / "run"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and time.perf_counter() - t0 < 5.0
    assert err.count("\n") == 1 and err.startswith("defog train: error: cannot download 'mujoco/hopper/medium-v0'")
    assert not (tmp_path / "run").exists()  # nothing written before the dataset is there


def test_train_download_check_offline_exit_2(tmp_path, offline, capsys):
    from torchrl_defog.cli import main

    rc = main(["train", "--preset", "tiny", "--dataset", HUB_ID, "--dataset-root", str(tmp_path),
               "--download", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "no connection to the Minari server" in err


def test_train_download_is_refused_under_torchrun(tmp_path, offline, monkeypatch, capsys):
    from torchrl_defog.cli import main

    monkeypatch.setenv("WORLD_SIZE", "2")
    rc = main(["train", "--preset", "tiny", "--dataset", HUB_ID, "--dataset-root", str(tmp_path),
               "--download", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "refused under torchrun" in err


def test_train_download_with_the_dataset_there_fetches_nothing(hub, tmp_path, offline):
    from torchrl_defog.configs import get_preset
    from torchrl_defog.trainers.train_cmd import fetch_dataset

    fetch_dataset(get_preset("tiny", dataset=HUB_ID, dataset_root=str(tmp_path)))  # `offline` refuses any fetch


def test_stats_carry_reference_returns_optionally(hub, tmp_path):
    from dataclasses import replace

    stats = DatasetStats.from_dataset(load_dataset(HUB_ID, root=tmp_path), info=dataset_info(HUB_ID, root=tmp_path))
    d = stats.to_dict()
    assert stats.ref_min_score is None and "ref_min_score" not in d  # unset: the dict of before
    assert DatasetStats.from_dict(d) == stats  # and a dict without them (an older checkpoint) loads
    with_refs = replace(stats, ref_min_score=HUB_REFS[0], ref_max_score=HUB_REFS[1])
    assert (with_refs.to_dict()["ref_min_score"], with_refs.to_dict()["ref_max_score"]) == HUB_REFS
    assert DatasetStats.from_dict(with_refs.to_dict()) == with_refs != stats
