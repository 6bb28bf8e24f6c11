import numpy as np
import pytest
import torch

from torchrl_defog.datasets import ENVS, LEVELS, dataset_id_for, env_entry, normalized_score


def test_reference_scores_are_d4rl():
    assert (ENVS["hopper"].ref_min_score, ENVS["hopper"].ref_max_score) == (-20.272305, 3234.3)
    assert ENVS["halfcheetah"].ref_max_score == 12135.0
    assert ENVS["walker2d"].ref_min_score == 1.629008
    assert {e.env_id for e in ENVS.values()} == {"Hopper-v5", "HalfCheetah-v5", "Walker2d-v5"}


@pytest.mark.parametrize("env", sorted(ENVS))
def test_normalized_score_endpoints_and_types(env):
    e = ENVS[env]
    assert normalized_score(env, e.ref_min_score) == pytest.approx(0.0)
    assert normalized_score(e.env_id, e.ref_max_score) == pytest.approx(100.0)
    mid = 0.5 * (e.ref_min_score + e.ref_max_score)
    out = normalized_score(env, np.array([mid, e.ref_max_score]))
    np.testing.assert_allclose(out, [50.0, 100.0])
    t = normalized_score(env, torch.tensor([e.ref_min_score], dtype=torch.float64))
    assert isinstance(t, torch.Tensor) and abs(float(t)) < 1e-9


def test_hopper_score_value():
    # 100 * (1600 + 20.272305) / (3234.3 + 20.272305)
    assert normalized_score("hopper", 1600.0) == pytest.approx(49.784492, abs=1e-5)


def test_unknown_env_and_level():
    with pytest.raises(ValueError, match="unknown env 'ant'"):
        env_entry("ant")
    with pytest.raises(ValueError, match="unknown level 'medium-expert'"):
        dataset_id_for("hopper", "medium-expert")
    assert dataset_id_for("Walker2d-v5", "medium-replay") == "defog/walker2d/medium-replay-v0"
    assert LEVELS == ("expert", "medium", "medium-replay", "random")
