"""benchmarks/results.py: resumable, splittable, report regenerated from the run directories."""
import importlib.util
import json
import shutil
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
    runs = out / "runs" / "hopper-medium" / "seed0"
    sweeps = runs / "defog" / "sweeps"  # each run's sweeps in its own directory, named as defog eval names them
    assert sorted(p.name for p in sweeps.glob("*.json")) == ["DeFog (main).json", "DeFog.json"]
    assert [p.name for p in (runs / "ft_action_head" / "sweeps").glob("*.json")] == ["DeFog f_action-head.json"]
    ft_cfg = json.loads((runs / "ft_action_head" / "config.json").read_text())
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
    assert (runs / "dt" / "sweeps" / "DT.json").exists()
    report = (out / "RESULTS.md").read_text()
    row = next(line for line in report.splitlines() if line.startswith("| hopper-medium |"))
    assert "missing" not in row.split("|")[2], row  # claim 1 now judged from DeFog and DT
    summary = json.loads((out / "summary.json").read_text())
    assert {r["agent"] for r in summary} == {"DeFog", "DeFog (main)", "DT", "DeFog f/action-head"}

    # a subset of agents: only the DT sweep of seed 1 (its run is trained, nothing else is)
    assert results.main(["--envs", "hopper", "--levels", "medium", "--seeds", "1", "--out", str(out),
                         "--agents", "DT"] + TINY) == 0
    assert [p.name for p in (out / "runs" / "hopper-medium" / "seed1" / "dt" / "sweeps").glob("*.json")] == ["DT.json"]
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

    # ... and from the run directories wherever they lie (another tree, moved runs): the same tables
    moved = tmp_path / "elsewhere"
    shutil.copytree(out / "runs", moved / "a" / "b")
    assert results.main(["--from", str(moved), "--out", str(tmp_path / "rep")]) == 0
    assert _tables(tmp_path / "rep" / "RESULTS.md") == _tables(out / "RESULTS.md")


def _tables(path):
    """RESULTS.md without its first lines (the command) and the cost table (times differ)."""
    text = path.read_text()
    return text.split("## The paper's claims", 1)[1].split("## Cost per run", 1)[0]


def _sweep(agent, returns, env="hopper"):
    from torchrl_defog.eval.sweep import DropRateSweep

    eps = [{"condition": f"{d:g}", "drop_rate": d, "episode": i, "return": r, "length": 10}
           for d, rs in returns.items() for i, r in enumerate(rs)]
    return DropRateSweep(env=env, agent=agent, seed=1000, target_return=4000.0, episodes=eps,
                         ref_min_score=0.0, ref_max_score=1000.0)


def _run(root, name, seed, agents, preset="hopper-medium-base"):
    rd = root / name
    (rd / "sweeps").mkdir(parents=True)
    (rd / "config.json").write_text(json.dumps({"env": "hopper", "level": "medium", "seed": seed, "preset": preset}))
    for agent, returns in agents.items():
        _sweep(agent, returns).to_json(rd / "sweeps" / f"{agent}.json")
    return rd


def test_report_over_run_dirs_and_the_old_layout(results, tmp_path):
    """Runs anywhere under the roots, sweeps of the older <out>/sweeps/<setting>/seed<s>/ layout
    beside them; one run per (setting, seed, agent)."""
    runs = tmp_path / "runs"
    _run(runs, "x/defog/s0", 0, {"DeFog": {0.0: [800, 820], 0.8: [600, 640]}})
    _run(runs, "dt/s0", 0, {"DT": {0.0: [850, 850], 0.8: [100, 120]}})
    old = tmp_path / "old"
    _sweep("DT", {0.0: [750, 750], 0.8: [150, 150]}).to_json(old / "sweeps" / "hopper-medium" / "seed1" / "DT.json")
    assert results.budget_of([runs]) == "base"
    assert results.main(["--from", str(runs), str(old), "--out", str(tmp_path / "rep")]) == 0
    report = (tmp_path / "rep" / "RESULTS.md").read_text()
    assert "(`base` preset)" in report
    assert "| DT | 80.0 ± 5.0 | 13.0 ± 2.0 | **46.5** | 2 |" in report  # seed 0 (run dir) and seed 1 (old layout)
    assert "| DeFog | 81.0 ± 1.0 | 62.0 ± 2.0 | **71.5** | 1 |" in report
    _run(runs, "again/dt", 0, {"DT": {0.0: [1, 1], 0.8: [1, 1]}})
    with pytest.raises(SystemExit, match="two sweeps of 'DT' on hopper-medium seed 0"):
        results.main(["--from", str(runs), "--out", str(tmp_path / "rep")])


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


def _rows(agent, env, ys, rates=(0.0, 0.7, 0.8)):
    return [{"agent": agent, "env": env, "drop_rate": d, "normalized_mean": y, "seeds": 3} for d, y in zip(rates, ys)]


def test_claims_of_the_schedule_variant_use_its_own_main_stage(results):
    S = results.SCHEDULE
    agg = (_rows(S, "s", [80, 70, 60]) + _rows(f"{S} (main)", "s", [80, 60, 50]) + _rows("DT", "s", [85, 40, 30])
           + _rows("DeFog", "s", [3, 3, 3]) + _rows("DeFog (main)", "s", [90, 90, 90]))
    assert [ok for _, ok, _ in results.claims(agg, "s", S)] == [True, True, True]
    assert [ok for _, ok, _ in results.claims(agg, "s")] == [False, None, False]  # the constant-rate agents


def test_schedule_verdict_rule(results):
    S, settings = results.SCHEDULE, [f"s{i}" for i in range(9)]

    def agg(better, lose_claim1=()):
        rows = []
        for i, s in enumerate(settings):
            rows += _rows("DT", s, [50, 10, 5]) + _rows("DeFog", s, [50, 40, 35]) + _rows("DeFog (main)", s, [50, 40, 35])
            sched = [52, 45, 40] if i < better else [50, 30, 25]
            if s in lose_claim1:
                sched = [30, 80, 80]  # a better mean, but claim 1 lost at drop 0
            rows += _rows(S, s, sched) + _rows(f"{S} (main)", s, sched)
        return rows

    lines, decision = results.schedule_verdict(agg(6), settings)
    assert decision is True and "beats the constant rate on 6 of 9" in lines[-1]
    assert "| s0 | 41.7 | 45.7 | yes | PASS | PASS | 3 / 3 |" in lines
    assert results.schedule_verdict(agg(5), settings)[1] is False
    lines, decision = results.schedule_verdict(agg(6, lose_claim1=("s8",)), settings)
    assert decision is False and "loses claim 1 on s8" in lines[-1] and "7 of 9" in lines[-1]
    partial = [r for r in agg(9) if not (r["env"] == "s3" and r["agent"] == S)]
    lines, decision = results.schedule_verdict(partial, settings)
    assert decision is None and "8 of 8" in lines[-1] and "1 of 9 settings missing, 0 with fewer" in lines[-1]
    thin = [dict(r, seeds=2) if r["env"] == "s0" else r for r in agg(9)]  # two seeds on one setting
    lines, decision = results.schedule_verdict(thin, settings)
    assert decision is None and "0 of 9 settings missing, 1 with fewer than 3 seeds" in lines[-1]


def test_cost_table_counts_cpu_seconds_of_whole_runs(results):
    cpu = "AMD EPYC (AVX2)"
    timing = {"defog": [
        {"run": "defog", "train_cpu_s": 400.0, "total_cpu_s": 480.0, "cpu": cpu},
        {"run": "defog", "train_cpu_s": 500.0, "total_cpu_s": 560.0, "cpu": cpu},
        {"run": "defog", "train_cpu_s": 100.0, "total_cpu_s": 180.0, "cpu": cpu, "resumed": True},
        {"run": "defog", "train_cpu_s": 900.0, "total_cpu_s": 980.0, "cpu": cpu, "dataset_in_train": True},
    ], "dt": [{"run": "dt", "train_s": 235.0, "total_s": 252.0}]}
    lines = results.cost_table(timing)
    assert f"| defog | {cpu} | 4 | 450 | 520 | 0.61 |" in lines  # means of the two whole runs, hours of all four
    assert "| dt | not recorded | 1 | 235 (wall s) | 252 (wall s) | 0.07 |" in lines
    assert lines[-2] == "Code versions of the runs: `not recorded` (5 runs)"
    timing["dt"].append({"run": "dt", "train_cpu_s": 1.0, "total_cpu_s": 2.0, "cpu": cpu, "code": "abc1234"})
    assert results.cost_table(timing)[-2] == ("Code versions of the runs: `abc1234` (1 runs), `not recorded` (5 runs)"
                                              " (more than one: their numbers may differ in rounding)")


def test_a_run_dir_of_another_budget_is_refused(results, tmp_path):
    from torchrl_defog.configs import get_preset

    rd = tmp_path / "td3bc"
    rd.mkdir()
    (rd / "config.json").write_text(json.dumps({"steps": 3000}))
    with pytest.raises(ValueError, match="trained with steps=3000, this grid asks for steps=30000"):
        results._check_same_run(rd, get_preset("hopper-medium-base").replace(steps=30000))
    results._check_same_run(rd, get_preset("hopper-medium-base").replace(steps=3000))  # the same budget: fine


def test_the_schedule_runs_on_every_setting(results):
    import argparse

    args = argparse.Namespace(envs=list(results.ENVS), levels=list(results.LEVELS), seeds=[0], runs=["schedule"],
                              agents=None, budget="base")
    assert len(results.jobs_for(args)) == 9


def test_finished_files_are_what_git_keeps(results, tmp_path):
    out = tmp_path / "base"
    done = _run(out / "runs" / "hopper-medium" / "seed0", "defog", 0, {"DeFog": {0.0: [1, 2]}})
    (done / "timing.json").write_text("{}")
    (done / "final.pt").write_bytes(b"x")
    training = _run(out / "runs" / "hopper-medium" / "seed1", "defog", 1, {})  # no timing.json yet
    (out / "RESULTS.md").write_text("r")
    files = results.finished_files(out)
    assert files == [done / "config.json", done / "timing.json", done / "sweeps" / "DeFog.json", out / "RESULTS.md"]
    assert training / "config.json" not in files
    # and results/.gitignore ignores what is not on the list
    ignore = (ROOT / "results" / ".gitignore").read_text()
    assert "!**/sweeps/*.json" in ignore and "!config.json" in ignore and "data/" in ignore


def test_the_committed_results_tree_rebuilds_its_report(results, tmp_path):
    """results/base in git (finished runs' configs, timings, sweeps) gives a report on any clone,
    and every finished run there says which CPU it ran on."""
    tree = ROOT / "results" / "base"
    finished = sorted(tree.glob("runs/*/seed*/*/timing.json"))
    if not finished:
        pytest.skip("no finished run committed yet")
    shutil.copytree(tree / "runs", tmp_path / "runs", ignore=shutil.ignore_patterns("*.pt", "logs", ".lock"))
    assert results.main(["--from", str(tmp_path / "runs"), "--out", str(tmp_path / "rep")]) == 0
    report = (tmp_path / "rep" / "RESULTS.md").read_text()
    for timing in finished:
        t = json.loads(timing.read_text())
        assert t["cpu"] and t["total_cpu_s"] > 0
        assert f"| {t['run']} | {t['cpu']} |" in report
        for sweep in (timing.parent / "sweeps").glob("*.json"):
            assert f"| {sweep.stem.replace('_', '/')} |" in report  # each agent has a row


def test_a_finished_run_of_another_budget_is_refused_too(results, tmp_path):
    """A finished TD3+BC run of 3000 updates is not 'already done' for a 30000-update grid."""
    rd = results.run_dir(tmp_path, "hopper-medium", 0, "td3bc")
    _run(rd.parent, "td3bc", 0, {"TD3+BC": {0.0: [1, 2]}})
    (rd / "config.json").write_text(json.dumps({"env": "hopper", "level": "medium", "seed": 0, "steps": 3000}))
    args = ("hopper-medium", 0, "td3bc", str(tmp_path), "base", 2, [0.0], 15)
    with pytest.raises(ValueError, match="trained with steps=3000, this grid asks for steps=30000"):
        results._job(*args, 30000, 1.0)
    assert results._job(*args, 3000, 1.0) == "hopper-medium seed 0 td3bc: already done"


def test_a_finetune_variant_on_a_fresh_clone_remakes_its_main_stage(results, tmp_path, capsys):
    """On a fresh clone a finished defog run has its config, timing and sweeps but no checkpoint
    (they stay out of git): a finetune variant then trains that run again for its main.pt, the
    same weights as the first time (same config, seed, CPU and code), instead of waiting for a
    file nobody makes. The defog run's sweeps are kept and the remake's cost is kept apart."""
    import torch

    out = tmp_path / "res"
    args = ["--envs", "hopper", "--levels", "medium", "--seeds", "0", "--out", str(out)] + TINY
    assert results.main(args + ["--runs", "defog"]) == 0
    rd = results.run_dir(out, "hopper-medium", 0, "defog")
    first = torch.load(rd / "main.pt", weights_only=True)["policy_state"]
    kept = set(results.finished_files(out))
    for path in sorted(rd.rglob("*"), reverse=True):  # what a clone of the committed tree holds
        if path.is_file() and path not in kept:
            path.unlink()
        elif path.is_dir() and not any(path.iterdir()):
            path.rmdir()
    assert not (rd / "main.pt").exists() and (rd / "sweeps" / "DeFog.json").exists()
    sweep_before = (rd / "sweeps" / "DeFog.json").read_bytes()
    capsys.readouterr()

    assert results.main(args + ["--runs", "ft_action_head", "--wait", "1"]) == 0
    log = capsys.readouterr().out
    assert "main.pt is not there" in log and "SKIPPED" not in log, log
    again = torch.load(rd / "main.pt", weights_only=True)["policy_state"]
    assert again.keys() == first.keys()
    assert all(torch.equal(again[k], first[k]) for k in first)
    assert (rd / "sweeps" / "DeFog.json").read_bytes() == sweep_before
    ft = results.run_dir(out, "hopper-medium", 0, "ft_action_head")
    assert (ft / "sweeps" / "DeFog f_action-head.json").exists()
    timing = json.loads((ft / "timing.json").read_text())
    assert timing["main_remade_cpu_s"] > 0 and timing["main_remade_on"] == timing["cpu"]


def test_an_unfinished_defog_run_is_not_remade_by_a_finetune_variant(results, tmp_path):
    """Without the defog run's sweeps the finetune variant waits for that run's own job."""
    out = tmp_path / "res"
    args = ("hopper-medium", 0, "ft_action_head", str(out), "base", 2, [0.0], 15)
    line = results._job(*args, 30000, 0.01, None, "tiny")
    assert "SKIPPED" in line and "main.pt not there" in line
    assert not results.run_dir(out, "hopper-medium", 0, "defog").exists()


def test_progress_counts_the_jobs_to_run_and_the_time_left(results, monkeypatch):
    clock = iter([100.0, 160.0, 400.0])
    monkeypatch.setattr(results.time, "perf_counter", lambda: next(clock))
    progress = results._Progress(todo=3, total=5, t0=40.0)
    assert progress.start_line() == "5 jobs: 2 already done, 3 to run"
    assert progress.after(True) == ""  # done before the grid started: costs no clock reading
    assert progress.after(False) == ", 1/3 run, ~2 min left"
    assert progress.after(False) == ", 2/3 run, ~1 min left"  # 120 s for 2: 60 s per job
    assert progress.after(False) == ", 3/3 run"
    assert results._duration(7200) == "2.0 h" and results._duration(600) == "10 min"


def test_means_table_exact_small_case(results):
    agg = [{"env": "hopper-medium", "agent": "DeFog", "drop_rate": d, "normalized_mean": m, "seeds": 3}
           for d, m in ((0.0, 60.0), (0.5, 40.0))]
    agg += [{"env": "hopper-medium", "agent": "DT", "drop_rate": 0.0, "normalized_mean": 50.0, "seeds": 2},
            {"env": "hopper-medium", "agent": "DT", "drop_rate": 0.5, "normalized_mean": 10.0, "seeds": 2},
            {"env": "walker2d-medium", "agent": "DT", "drop_rate": 0.0, "normalized_mean": 7.0, "seeds": 1}]
    lines, full = results._means_table(agg, ["hopper-medium", "walker2d-medium"], ["DeFog", "TD3+BC", "DT"])
    assert full == 3
    assert lines == ["| setting | DeFog | DT |", "|---|---|---|",  # no TD3+BC anywhere: no column
                     "| hopper-medium | 50.0 | 30.0 (2 seeds) |",
                     "| walker2d-medium | - | 7.0 (1 seed) |"]


def test_report_over_runs_without_sweeps_names_the_switch(results, tmp_path):
    (tmp_path / "grid" / "0").mkdir(parents=True)
    (tmp_path / "grid" / "0" / "config.json").write_text(json.dumps({"env": "hopper", "level": "medium", "seed": 0}))
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit, match=r"1 run directories there have no sweeps/\*\.json: .*drop_sweep\.enabled=true"):
        results.main(["--from", str(tmp_path / "grid"), "--out", str(tmp_path / "out")])
    with pytest.raises(SystemExit, match="train the grid first"):
        results.main(["--from", str(tmp_path / "empty"), "--out", str(tmp_path / "out")])


def test_candidate_runs_set_their_train_process(results, tmp_path):
    for run, (_, fields) in results.CANDIDATES.items():
        cfg = results.run_config("hopper-medium", 0, run, tmp_path, "base", 30000)
        assert all(getattr(cfg, k) == (tuple(v) if isinstance(v, tuple) else v) for k, v in fields.items()), run
        assert cfg.drop_rate_range == (0.0, 1.0)
    assert set(results.DEV_SETTINGS) <= {f"{e}-{lv}" for e in results.ENVS for lv in results.LEVELS}


def test_recipe_choice_and_budget_runs(results, tmp_path, monkeypatch, capsys):
    """The development table chooses by the rule; the budget runs multiply the steps and the report
    plots the share kept at 0.8 against the training CPU seconds."""
    out = tmp_path / "res"
    args = ["--envs", "hopper", "--levels", "medium", "--seeds", "0", "--out", str(out)] + TINY
    assert results.main(args + ["--runs", "defog", "dt", "rr_both", "rr_main"]) == 0
    from torchrl_defog.eval import aggregate_seeds

    agg = aggregate_seeds(results.load_rows([out]))
    lines, choice = results.choose_recipe(agg, dev=("hopper-medium",), min_seeds=1)
    assert choice is None  # rr_hi and rr_window have not run: not chosen yet
    assert any("DeFog U(0,1) both stages" in line for line in lines)
    cfg = results.run_config("hopper-medium", 0, "dt_x3", out, "base", 30000)
    base = results.run_config("hopper-medium", 0, "dt", out, "base", 30000)
    assert (cfg.steps, cfg.warmup_steps) == (3 * base.steps, 3 * base.warmup_steps) and cfg.method == "dt"
    monkeypatch.setattr(results, "RECIPE", None)
    with pytest.raises(ValueError, match="no random-rate recipe is chosen yet"):
        results.run_config("hopper-medium", 0, "recipe_x3", out, "base", 30000)
    monkeypatch.setattr(results, "RECIPE", "rr_both")
    monkeypatch.setitem(results.AGENTS_OF, "recipe_x3", [(results._budget_agent("recipe_x3"), "final.pt")])
    cfg = results.run_config("walker2d-medium", 0, "recipe_x10", out, "base", 30000)
    assert cfg.drop_rate_range == (0.0, 1.0) and cfg.finetune_drop_rate_range == (0.0, 1.0)
    assert results.main(args + ["--runs", "dt_x3", "recipe_x3"]) == 0
    report = (out / "RESULTS.md").read_text()
    assert "## Claim 2 against compute" in report and (out / "budget_claim2.png").stat().st_size > 0
    assert "| hopper-medium | DeFog U(0,1) both stages x3 | x3 |" in report and "| hopper-medium | DT x3 | x3 |" in report
    todo = report.split("Budget runs not finished yet", 1)[1].split("\n", 1)[0]
    assert "hopper-medium dt_x10 seed 0" in todo and "walker2d-medium recipe_x3 seed 1" in todo
    assert "hopper-medium dt_x3 seed 0" not in todo and "hopper-medium recipe_x3 seed 0" not in todo
    command = todo.split("This runs them", 1)[1]
    assert f"--out {out} --envs hopper walker2d --levels medium --seeds 0 1 --runs " in command
    runs_left = command.split("--runs ", 1)[1].split(" --workers", 1)[0].split()
    assert "recipe_x3" in runs_left and "dt_x10" in runs_left and set(runs_left) <= set(results.BUDGET_RUNS)
    assert "## The random-rate recipe against the constant rate" in report
    assert "recipe: claim 1" in report
    capsys.readouterr()
