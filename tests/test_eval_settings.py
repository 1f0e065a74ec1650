"""How a policy is evaluated (EvalSettings) and what its rows are about (EvalLabels): one object each."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pandas as pd
import pytest
import typer.main

from kintsugi_sim.commands import policy as policy_commands
from kintsugi_sim.policy.eval_settings import LABEL_COLUMNS, EvalLabels, EvalSettings
from kintsugi_sim.policy.evaluate import nominal_starts
from kintsugi_sim.task.conditions import protocol_g_conditions
from kintsugi_stats.tables import validate_table


def test_the_eval_command_takes_its_defaults_and_help_from_the_settings():
    command = typer.main.get_command(policy_commands.app).commands["eval"]
    options = {p.name: p for p in command.params}
    settings = {f.name: f for f in fields(EvalSettings)}
    for option, name in (("attempts", "attempts"), ("repeat_attempts", "repeat_attempts"),
                         ("eval_seed", "eval_seed"), ("envs", "num_envs")):
        assert options[option].default == settings[name].default, option
        assert options[option].help == settings[name].metadata["help"], option


def test_batches_follow_the_job_list():
    # jobs = starts x attempts; E = min(num_envs, jobs); batches = ceil(jobs / E)
    starts = nominal_starts(5, eval_seed=3)
    assert (EvalSettings(image_size=32, num_envs=2).slots(starts), EvalSettings(image_size=32, num_envs=2)
            .batch_count(starts)) == (2, 3)
    repeated = EvalSettings(image_size=32, num_envs=16, attempts=3, repeat_attempts=True)
    assert (repeated.slots(starts), repeated.batch_count(starts)) == (15, 1)
    wide = EvalSettings(image_size=32, num_envs=4, attempts=3, repeat_attempts=True)
    assert (wide.slots(starts), wide.batch_count(starts)) == (4, 4)


def test_settings_refuse_bad_values_by_name_and_a_condition_is_swapped_in_a_copy():
    with pytest.raises(ValueError, match="set EvalSettings.repeat_attempts"):
        EvalSettings(image_size=32, attempts=2)
    for bad, message in ((dict(num_envs=0), "EvalSettings.num_envs must be an integer >= 1"),
                         (dict(image_size=32.0), "EvalSettings.image_size must be an integer >= 1"),
                         (dict(eval_seed=-1), "EvalSettings.eval_seed must be an integer >= 0"),
                         (dict(horizon=True), "EvalSettings.horizon must be an integer >= 1")):
        with pytest.raises(ValueError, match=message):
            EvalSettings(**{"image_size": 32, **bad})
    base = EvalSettings(image_size=np.int64(32), eval_seed=7)
    assert type(base.image_size) is int
    clutter = protocol_g_conditions()[0]
    moved = base.for_condition(clutter)
    assert moved.condition is clutter and base.condition is None and moved.eval_seed == 7


def test_labels_go_in_front_of_the_rows_once():
    rows = pd.DataFrame({"start_id": ["nominal-1", "nominal-2"], "success": [True, False]})
    labelled = EvalLabels(protocol="A", track="recovery", variant="V3", matching="difficulty",
                          training_seed=np.int64(7001)).apply(rows)
    assert list(labelled.columns) == [*LABEL_COLUMNS, "start_id", "success"]
    assert labelled["training_seed"].dtype == np.int64 and (labelled["training_seed"] == 7001).all()
    assert (labelled["variant"] == "V3").all() and list(rows.columns) == ["start_id", "success"]
    with pytest.raises(ValueError, match=r"already labelled: columns \['protocol'"):
        EvalLabels().apply(labelled)
    for bad, name in ((dict(protocol=""), "protocol"), (dict(variant=3), "variant"),
                      (dict(training_seed=-1), "training_seed")):
        with pytest.raises(ValueError, match=f"EvalLabels.{name}"):
            EvalLabels(**bad)


def test_unlabelled_rows_are_not_an_eval_outcomes_table():
    # the schema names the missing label columns, so unlabelled rows cannot be written as a shipped table
    rows = pd.DataFrame({"start_id": ["nominal-1"], "success": [True]})
    with pytest.raises(Exception, match="protocol"):
        validate_table(rows, "eval_outcomes")
