"""Protocol G condition ids: built once, parsed back exactly, bad ids named."""

import pandas as pd
import pytest

from kintsugi_sim.task.conditions import protocol_g_conditions
from kintsugi_stats.condition_ids import (
    ProtocolGConditionId,
    condition_profiles,
    parse_protocol_g_condition_id,
    protocol_g_condition_id,
)
from kintsugi_stats.paper import PROTOCOL_G_CONDITIONS


def test_the_task_conditions_parse_back_to_their_seed_and_profile():
    conditions = protocol_g_conditions()
    assert len(conditions) == 8
    for condition in conditions:
        parts = parse_protocol_g_condition_id(condition.condition_id)
        assert parts == ProtocolGConditionId(condition.clutter_seed, condition.profile.name)
        assert str(parts) == condition.condition_id


def test_ids_match_the_paper_table_iii_conditions():
    # the paper's Table III lists each condition by clutter seed and profile (kintsugi_stats.paper)
    paper = {protocol_g_condition_id(s, p) for s, p in zip(PROTOCOL_G_CONDITIONS["clutter_seed"],
                                                           PROTOCOL_G_CONDITIONS["profile"])}
    assert paper == {c.condition_id for c in protocol_g_conditions()}
    assert "G-20261706-heavy_object" in paper


def test_profiles_of_a_column_keep_its_index():
    ids = pd.Series(["G-20261706-high_friction", "G-20261709-heavy_object", "G-20261706-high_friction"],
                    index=[4, 9, 2])
    assert condition_profiles(ids).to_dict() == {4: "high_friction", 9: "heavy_object", 2: "high_friction"}


@pytest.mark.parametrize("bad", ["heavy_object", "G-heavy_object", "G-2026-", "G-x1-heavy_object",
                                 "nominal", "G-2026-Heavy"])
def test_malformed_ids_are_named(bad):
    with pytest.raises(ValueError, match=f"{bad!r} is not of the form"):
        parse_protocol_g_condition_id(bad)
    with pytest.raises(ValueError, match=f"{bad!r} is not of the form"):
        condition_profiles(pd.Series(["G-20261706-high_friction", bad]))


@pytest.mark.parametrize("seed, profile", [(-1, "heavy_object"), (20261706, "heavy-object"), (20261706, "")])
def test_ids_that_could_not_be_parsed_back_are_refused(seed, profile):
    with pytest.raises(ValueError, match="no Protocol G condition id"):
        protocol_g_condition_id(seed, profile)
