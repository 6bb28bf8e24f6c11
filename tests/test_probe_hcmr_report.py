"""benchmarks/probe_hcmr.py: the halfcheetah-medium-replay probe's tables rebuilt from its kept results."""
import importlib.util
import json
import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("probe_hcmr", ROOT / "benchmarks" / "probe_hcmr.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_tables_agree_with_the_kept_results_and_a_changed_result_is_caught(tmp_path, capsys):
    probe = _script()
    assert probe.main(["--check"]) == 0
    tables = probe.table(probe.DOCS)
    # the conclusion's figures (RESULTS.md) are in them: DeFog at 0.8 after DT's first 50 steps
    assert "| DeFog (final) | 0.8 | -1 | -1 | 1594 | 1509 | -1 | -1 | -1 | -1 |" in tables
    assert "| DT | - | 11.2 (1106) | 2.2 (-2) | 2.2 (-2) | 381.1 |" in tables
    docs = tmp_path / "probe_hcmr"
    shutil.copytree(probe.DOCS, docs)
    kick = docs / "kick_defog0.8_final_dt50.json"
    data = json.loads(kick.read_text())
    data["summary"][-1]["return_mean"] += 100.0
    kick.write_text(json.dumps(data))
    assert probe.main(["--check", "--docs", str(docs)]) == 1
