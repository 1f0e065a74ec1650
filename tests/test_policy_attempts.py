"""Repeated attempts of a deterministic policy: refused unless asked, and their disagreement counted."""

import pytest

pytest.importorskip("mujoco", reason="simulator tests need the 'sim' extra: pip install -e '.[sim]'")


def test_repeated_attempts_are_refused_unless_asked_and_their_disagreement_is_counted():
    import pandas as pd

    from kintsugi_sim.policy.eval_settings import EvalSettings
    from kintsugi_sim.policy.evaluate import repeated_outcomes

    with pytest.raises(ValueError, match="set EvalSettings.repeat_attempts"):
        EvalSettings(image_size=32, attempts=2)
    assert EvalSettings(image_size=32, attempts=2, repeat_attempts=True).attempts == 2
    rows = pd.DataFrame({"start_id": ["a", "a", "b", "b", "c"], "success": [True, False, True, True, False]})
    assert repeated_outcomes(rows) == (2, 1)  # a and b repeated; only a's attempts disagree
    assert repeated_outcomes(rows.iloc[[0, 2, 4]]) == (0, 0)
