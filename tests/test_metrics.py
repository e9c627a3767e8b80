import pytest

from ask4help.evaluation.metrics import aggregate, aggregate_repeats, spl


def test_spl_hand_made_cases():
    assert spl(True, 10, 10) == 1.0
    assert spl(True, 10, 20) == 0.5
    assert spl(True, 10, 5) == 1.0  # never above 1
    assert spl(False, 10, 10) == 0.0
    with pytest.raises(ValueError):
        spl(True, 0, 3)


def test_aggregates_are_means_over_episodes_and_std_across_repeats():
    agg = aggregate([{"success": 1.0, "spl": 0.5}, {"success": 0.0, "spl": 0.0}])
    assert agg == {"success": 0.5, "spl": 0.25, "episodes": 2}
    rep = aggregate_repeats([{"success": 0.4, "episodes": 5}, {"success": 0.6, "episodes": 5}])
    assert rep["success"] == pytest.approx(0.5) and rep["success_std"] == pytest.approx(0.1)
