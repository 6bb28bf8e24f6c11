"""benchmarks/predicted_report.py: the predicted-frame report, rebuilt from sweep files alone."""
import importlib.util
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONDITIONS = ["0", "0.1", "0.2", "0.3", "0.4", "0.5", "0.6", "0.7", "0.8", "0.9",
              "MarkovDrop(p_keep_to_drop=0.025, p_drop_to_drop=0.9)",
              "MarkovDrop(p_keep_to_drop=0.1, p_drop_to_drop=0.9)",
              "MarkovDrop(p_keep_to_drop=0.4, p_drop_to_drop=0.9)"]


@pytest.fixture(scope="module")
def report():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        spec = importlib.util.spec_from_file_location("predicted_report", ROOT / "benchmarks" / "predicted_report.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        yield mod
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))


def _sweep(path: Path, agent: str, score_at) -> None:
    """A sweep of two episodes per condition whose normalised score is ``score_at(rate)`` (the
    reference returns 0 and 100, so a return is its normalised score)."""
    from torchrl_defog.eval import DropRateSweep

    episodes = []
    for cond in CONDITIONS:
        rate = float(cond) if not cond.startswith("Markov") else 0.5
        for e in range(2):
            episodes.append({"condition": cond, "drop_rate": rate, "episode": e, "return": score_at(rate) + e - 0.5,
                             "length": 100})
    DropRateSweep(env="hopper", agent=agent, seed=1000, target_return=100.0, episodes=episodes,
                  ref_min_score=0.0, ref_max_score=100.0, ref_source="builtin:hopper").to_json(path)


def _setting(out: Path, setting: str, agents: dict, seed: int = 0) -> None:
    sd = out / setting / f"seed{seed}"
    (sd / "dyn").mkdir(parents=True)
    (sd / "config.json").write_text(json.dumps({"setting": setting, "seed": seed}))
    (sd / "timing.json").write_text(json.dumps({"cpu": "test CPU", "code": "src@test", "dyn_cpu_s": 80.0,
                                                "defog_remade_cpu_s": 300.0, "sweep_cpu_s/DT": 20.0}))
    k = list(range(1, 21))
    (sd / "dyn" / "dynamics.json").write_text(json.dumps({
        "open_loop": {"k": k, "model": [0.001 * i for i in k], "hold": [0.1 * i for i in k]}, "cpu_s": 80.0}))
    for agent, score_at in agents.items():
        _sweep(sd / "sweeps" / f"{agent}.json", agent, score_at)


def test_the_report_rebuilds_from_the_sweeps_and_compares_agents_on_common_settings(report, tmp_path):
    out = tmp_path / "predicted"
    held = lambda r: 80.0 - 70.0 * r  # noqa: E731 - DeFog with the frame held: falls with the rate
    _setting(out, "hopper-medium", {"DT": lambda r: 80.0 - 90.0 * r, "DeFog": held,
                                    "DeFog + predictor": lambda r: 80.0 - 5.0 * r,
                                    "DT + predictor": lambda r: 80.0 - 20.0 * r})
    # a second setting where only the held-frame agents and one predicted agent have run
    _setting(out, "walker2d-medium", {"DT": lambda r: 60.0 - 60.0 * r, "DeFog": held,
                                      "DT + predictor": lambda r: 95.0})
    page = tmp_path / "PAGE.md"
    page.write_text(f"# Results\n\nbefore\n\n{report.START}\nold text\n{report.END}\n\nafter\n")
    path = report.write_report(out, tmp_path / "no_grid", results_page=page)
    text = path.read_text()
    # the scores table: the predicted agent keeps its score at 0.8 where the held frame loses it
    row = next(line for line in text.splitlines() if line.startswith("| hopper-medium | DeFog + predictor |"))
    cells = [c.strip() for c in row.split("|")]
    assert cells[4] == "80.0" and cells[6] == "76.0", row  # drop 0 and drop 0.8
    # the best agent is chosen on the settings every agent has (hopper-medium only), not on the
    # walker2d-medium sweep that only DT + predictor has
    assert "the 1 settings every agent has runs on (DeFog aside) is `DeFog + predictor`" in text
    assert "Not decided yet" in text and "DeFog (held frames) stays" not in text  # one seed, 2 of 9 settings
    assert "claim 1 DeFog" in text and "| setting | DeFog mean |" in text
    # claims with each agent in DeFog's place, the predictor's error, the cost, the figure
    assert "DeFog + predictor: 1 / 2" in text
    assert "| hopper-medium | 1 | 0.0010 / 0.100 |" in text
    assert (out / "predicted_grid.png").stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["best"] == "DeFog + predictor" and summary["decision"] is None
    # the results page's summary, between its markers, from the same table
    page_text = page.read_text()
    assert "old text" not in page_text and page_text.startswith("# Results\n\nbefore\n\n")
    assert page_text.rstrip().endswith("after") and "| DeFog + predictor | " in page_text
    assert "Settings with runs (seeds 0): hopper-medium, walker2d-medium" in page_text


def test_a_seed_still_running_is_left_out_where_the_setting_has_a_complete_one(report, tmp_path):
    """The agents of a setting are compared on the same seeds: a second seed that only DT has swept
    so far must not move DT's mean away from the seeds the other agents have."""
    import predicted

    out = tmp_path / "predicted"
    scores = {a: (lambda r: 50.0) for a in predicted.AGENTS}
    scores["DeFog, predicted fills"] = lambda r: 40.0  # below 90% of DT at drop 0: claim 1 lost
    _setting(out, "hopper-medium", scores)
    _setting(out, "hopper-medium", {"DT": lambda r: 10.0}, seed=1)
    counted, running = report.counted_seed_dirs(out)
    assert [sd.name for sd in counted] == ["seed0"]
    assert [(sd.name, n, of) for sd, n, of in running] == [("seed1", 1, len(predicted.AGENTS))]
    page = tmp_path / "PAGE.md"
    page.write_text(f"# Results\n\n{report.START}\n{report.END}\n")
    text = report.write_report(out, tmp_path / "no_grid", results_page=page).read_text()
    row = next(line for line in text.splitlines() if line.startswith("| hopper-medium | DT |"))
    cells = [c.strip() for c in row.split("|")]
    assert cells[3] == "1" and cells[4] == "50.0", row  # one seed, seed 1's 10.0 not averaged in
    assert "| hopper-medium | 1 | 80.0 |" in text  # the cost table reads the counted seed too
    # the rule's two conditions for every agent, in the summary table
    short = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")] for line in text.splitlines()
             if line.startswith("| ") and line.count("|") == 10}
    assert short["DeFog, predicted fills"][-2] == "hopper-medium" and short["DeFog + predictor"][-2] == "none"
    assert short["DeFog"][-2] == "-"
    line = "Still running, not counted yet: hopper-medium seed 1 (1 of 8 agents swept)."
    assert line in text and line in page.read_text()
    assert "Settings with runs (seeds 0):" in page.read_text()
