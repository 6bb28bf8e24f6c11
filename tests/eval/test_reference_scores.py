"""Training and evaluation on a Minari hub dataset, and which reference returns ``defog eval``
normalises with: the checkpoint's, the dataset's, the env's built-in ones (saying why), or none
(a warning, NaN scores)."""
import json
import math
import time

import pytest

from tests.data.test_minari_hub import HUB_ID, HUB_REFS, _connect_error, _Socket, write_hub_dataset
from torchrl_defog.cli import main
from torchrl_defog.envs.registry import ENVS, EnvEntry
from torchrl_defog.eval.sweep import DropRateSweep, ReferenceScores
from torchrl_defog.io import load_checkpoint, save_checkpoint

HOPPER = ENVS["hopper"]
EVAL = ["--drop-rates", "0,0.8", "--episodes", "1", "--max-steps", "15", "--no-progress"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from torchrl_defog.configs import get_preset
    from torchrl_defog.trainers.recipe import train_run

    root = tmp_path_factory.mktemp("hub")
    write_hub_dataset(root / "minari")
    cfg = get_preset("tiny", dataset=HUB_ID, dataset_root=str(root / "minari"), steps=6, finetune_steps=4,
                     logger="none", checkpoint_every=0)
    out = train_run(cfg, root / "run", progress=False)
    return root, out


def _copy(trained, tmp_path, *, dataset_root=None, stats=None):
    """``final.pt`` with its config's ``dataset_root`` (and stats entries) replaced."""
    ck = load_checkpoint(trained[1]["final"])
    if dataset_root is not None:
        ck["config"]["dataset_root"] = str(dataset_root)
    for k in ("ref_min_score", "ref_max_score"):  # as a checkpoint that recorded none (older ones)
        ck["stats"].pop(k, None)
    ck["stats"].update(stats or {})
    return str(save_checkpoint(tmp_path / "final.pt", ck))


def _eval(ck, out, capsys, *extra):
    rc = main(["eval", f"hub={ck}", *EVAL, "--out", str(out), *extra])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_train_run_on_a_hub_dataset(trained):
    from torchrl_defog.data import DatasetStats, load_dataset

    root, out = trained
    ck = load_checkpoint(out["final"])
    assert ck["dataset"] == {"id": HUB_ID, "env_id": "Hopper-v5", "level": None}
    data = load_dataset(HUB_ID, root=root / "minari")
    expected = DatasetStats.from_dataset(data, action_low=[-1.0] * 3, action_high=[1.0] * 3)
    expected.ref_min_score, expected.ref_max_score = HUB_REFS  # train_run records the dataset's
    assert DatasetStats.from_dict(ck["stats"]) == expected
    assert (ck["stats"]["ref_min_score"], ck["stats"]["ref_max_score"]) == HUB_REFS


def test_eval_uses_the_datasets_reference_returns(trained, tmp_path, capsys):
    rc, out, err = _eval(trained[1]["final"], tmp_path, capsys)
    assert rc == 0 and err == ""
    lo, hi = HUB_REFS
    assert (f"hub: normalised with the reference returns of dataset '{HUB_ID}' (ref_min_score {lo:g}, "
            f"ref_max_score {hi:g})") in out.splitlines()
    sweep = json.loads((tmp_path / "hub.json").read_text())
    assert sweep["ref_source"] == f"dataset:{HUB_ID}"
    assert (sweep["ref_min_score"], sweep["ref_max_score"]) == HUB_REFS
    for row in sweep["summary"]:
        assert row["normalized_mean"] == pytest.approx(100 * (row["return_mean"] - lo) / (hi - lo))


def test_dataset_without_reference_returns_falls_back_to_builtin(trained, tmp_path, capsys):
    write_hub_dataset(tmp_path / "bare", refs=None)
    rc, out, _ = _eval(_copy(trained, tmp_path, dataset_root=tmp_path / "bare"), tmp_path / "e", capsys)
    assert rc == 0
    assert (f"hub: normalised with the built-in reference returns of hopper (ref_min_score {HOPPER.ref_min_score:g}, "
            f"ref_max_score {HOPPER.ref_max_score:g}): dataset '{HUB_ID}' has no ref_min_score/ref_max_score"
            ) in out.splitlines()
    sweep = json.loads((tmp_path / "e" / "hub.json").read_text())
    assert sweep["ref_source"] == "builtin:hopper" and sweep["ref_min_score"] == HOPPER.ref_min_score


def test_dataset_not_here_falls_back_to_builtin(trained, tmp_path, capsys):
    rc, out, _ = _eval(_copy(trained, tmp_path, dataset_root=tmp_path / "nothing"), tmp_path / "e", capsys)
    assert rc == 0
    line = next(ln for ln in out.splitlines() if ln.startswith("hub: "))
    assert "built-in reference returns of hopper" in line and f"dataset '{HUB_ID}' is not on this machine" in line


def test_reference_returns_recorded_in_the_checkpoint_come_first(trained, tmp_path, capsys):
    ck = _copy(trained, tmp_path, dataset_root=tmp_path / "nothing", stats={"ref_min_score": 0.0, "ref_max_score": 50.0})
    rc, out, _ = _eval(ck, tmp_path / "e", capsys)
    assert rc == 0
    assert f"hub: normalised with the reference returns of dataset '{HUB_ID}' (ref_min_score 0, ref_max_score 50)" in out
    assert json.loads((tmp_path / "e" / "hub.json").read_text())["ref_max_score"] == 50.0


def test_no_reference_returns_at_all_warns_and_gives_nan(trained, tmp_path, capsys, monkeypatch):
    write_hub_dataset(tmp_path / "bare", refs=None)
    monkeypatch.setitem(ENVS, "hopper", EnvEntry("hopper", "Hopper-v5", None, None))
    rc, out, err = _eval(_copy(trained, tmp_path, dataset_root=tmp_path / "bare"), tmp_path / "e", capsys)
    assert rc == 0
    assert err.splitlines() == [
        f"defog eval: warning: hub: no reference returns (dataset '{HUB_ID}' has no ref_min_score/ref_max_score): "
        "normalised scores are NaN"
    ]
    sweep = DropRateSweep.from_json(tmp_path / "e" / "hub.json")
    assert sweep.ref_source == "none" and sweep.ref_min_score is None
    assert all(math.isnan(r["normalized_mean"]) for r in sweep.summary())
    table = [ln.split() for ln in out.splitlines() if ln.startswith("hub ")]
    assert [row[-1] for row in table] == ["-", "-"]  # no normalised score in the table


def test_eval_download_offline_is_one_line_exit_2(trained, tmp_path, capsys, monkeypatch):
    from torchrl_defog.data import minari_hub as loader

    monkeypatch.setattr(loader.socket, "create_connection", lambda *a, **k: _Socket())
    monkeypatch.setattr("minari.download_dataset", _connect_error)
    ck = _copy(trained, tmp_path, dataset_root=tmp_path / "nothing")
    t0 = time.perf_counter()
    rc, _, err = _eval(ck, tmp_path / "e", capsys, "--download")
    assert rc == 2 and time.perf_counter() - t0 < 5.0
    assert err.count("\n") == 1 and err.startswith(f"defog eval: error: cannot download '{HUB_ID}'")


def test_reference_scores_describe_and_old_sweeps(tmp_path):
    ref = ReferenceScores.builtin("hopper", HOPPER.ref_min_score, HOPPER.ref_max_score, "why")
    assert ref.source == "builtin:hopper" and ref.describe().endswith(": why")
    assert ReferenceScores.builtin("x", 1.0, 1.0).source == "none"  # a zero-width pair is unusable
    old = {"env": "hopper", "agent": "a", "seed": 0, "target_return": 1.0, "ref_min_score": 0.0, "ref_max_score": 10.0,
           "episodes": [{"condition": "0", "drop_rate": 0.0, "episode": 0, "return": 5.0, "length": 3, "normalized": 50.0}]}
    (tmp_path / "old.json").write_text(json.dumps(old))  # a sweep written before ref_source existed
    sweep = DropRateSweep.from_json(tmp_path / "old.json")
    assert sweep.ref_source is None and sweep.summary()[0]["normalized_mean"] == 50.0
