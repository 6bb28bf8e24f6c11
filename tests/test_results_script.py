"""benchmarks/results.py: resumable, splittable, report regenerated from the per-run files."""
import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def results():
    spec = importlib.util.spec_from_file_location("results_script", ROOT / "benchmarks" / "results.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


TINY = ["--set", "hidden=16", "--set", "n_layer=1", "--set", "context_len=5", "--set", "batch_size=8",
        "--set", "steps=12", "--set", "finetune_steps=6", "--set", "warmup_steps=2", "--set", "update_interval=4",
        "--set", "checkpoint_every=6", "--set", "log_every=6", "--set", "max_drop_span=8",
        "--episodes", "2", "--max-steps", "15", "--rates", "0,0.8", "--dataset-size", "tiny", "--workers", "1"]


def test_subset_resume_and_report(results, tmp_path, capsys):
    out = tmp_path / "res"
    args = ["--envs", "hopper", "--levels", "medium", "--seeds", "0", "--out", str(out)] + TINY
    assert results.main(args + ["--runs", "defog", "ft_action_head"]) == 0
    sweeps = out / "sweeps" / "hopper-medium" / "seed0"
    assert sorted(p.name for p in sweeps.glob("*.json")) == ["DeFog.json", "DeFog__main.json", "DeFog_f_action-head.json"]
    ft_cfg = json.loads((out / "runs" / "hopper-medium" / "seed0" / "ft_action_head" / "config.json").read_text())
    assert ft_cfg["steps"] == 0 and ft_cfg["finetune_train"] == ["action_head"]
    assert ft_cfg["init_from"].endswith("defog/main.pt")
    report = (out / "RESULTS.md").read_text()
    assert "| hopper-medium | n/a (missing) | n/a (missing) |" in report  # no DT yet: claims 1-2 cannot be judged
    assert "## Ablations on hopper-medium" in report and (out / "results_grid.png").stat().st_size > 0
    capsys.readouterr()

    # a second sitting adds DT and re-runs nothing that is finished
    mtime = (sweeps / "DeFog.json").stat().st_mtime_ns
    assert results.main(args + ["--runs", "defog", "dt", "ft_action_head"]) == 0
    log = capsys.readouterr().out
    assert "hopper-medium seed 0 defog: already done" in log and "ft_action_head: already done" in log
    assert (sweeps / "DeFog.json").stat().st_mtime_ns == mtime
    assert (sweeps / "DT.json").exists()
    report = (out / "RESULTS.md").read_text()
    row = next(line for line in report.splitlines() if line.startswith("| hopper-medium |"))
    assert "missing" not in row.split("|")[2], row  # claim 1 now judged from DeFog and DT
    summary = json.loads((out / "summary.json").read_text())
    assert {r["agent"] for r in summary} == {"DeFog", "DeFog (main)", "DT", "DeFog f/action-head"}

    # a subset of agents: only the DT sweep of seed 1 (its run is trained, nothing else is)
    assert results.main(["--envs", "hopper", "--levels", "medium", "--seeds", "1", "--out", str(out),
                         "--agents", "DT"] + TINY) == 0
    assert [p.name for p in (out / "sweeps" / "hopper-medium" / "seed1").glob("*.json")] == ["DT.json"]
    assert sorted(p.name for p in (out / "runs" / "hopper-medium" / "seed1").iterdir()) == ["dt"]
    capsys.readouterr()
    report = (out / "RESULTS.md").read_text()
    args = ["--envs", "hopper", "--levels", "medium", "--seeds", "1", "--out", str(out), "--agents", "DT"] + TINY
    assert "## Ablations on hopper-medium" in report

    # the report alone is rebuilt from the files
    (out / "RESULTS.md").unlink()
    assert results.main(["--out", str(out), "--report-only"]) == 0
    assert (out / "RESULTS.md").read_text() == report.replace(
        "python benchmarks/results.py " + " ".join(args),
        f"python benchmarks/results.py --out {out} --report-only")


def test_claims_exact_small_case(results):
    def rows(agent, ys):
        return [{"agent": agent, "env": "s", "drop_rate": d, "normalized_mean": y} for d, y in zip((0.0, 0.7, 0.8), ys)]

    agg = rows("DeFog", [80, 70, 60]) + rows("DT", [85, 40, 30]) + rows("DeFog (main)", [80, 60, 50])
    (c1, ok1, _), (c2, ok2, d2), (c3, ok3, _) = results.claims(agg, "s")
    assert ok1 and ok2 and ok3 and d2 == "DeFog 75%, DT 35%"
    agg = rows("DeFog", [70, 40, 30]) + rows("DT", [85, 40, 35]) + rows("DeFog (main)", [70, 50, 40])
    assert [ok for _, ok, _ in results.claims(agg, "s")] == [False, False, False]
    # a flat curve at the score of doing nothing keeps "100%": claim 2 is not judged then
    agg = rows("DeFog", [2.2, 2.2, 2.2]) + rows("DT", [13.5, 2.2, 2.2]) + rows("DeFog (main)", [2.2, 2.2, 2.2])
    (_, ok1, _), (_, ok2, d2), _ = results.claims(agg, "s")
    assert ok1 is False and ok2 is None and d2 == "DeFog did not learn: 2.2 at drop 0"


def test_bad_set_is_refused(results, capsys):
    with pytest.raises(SystemExit):
        results.main(["--set", "nosuchfield=1", "--report-only"])
    assert "unknown config field 'nosuchfield'" in capsys.readouterr().err
