"""Short expert labels and the paper's teacher order (kintsugi_stats.labels)."""

import pytest

from kintsugi_stats.labels import expert_label, label_table, paper_order, teacher_seed

IDS = [
    "scripted-v1(noise=0.1,drop=0,offset=0)",
    "ppo-v1(s2026-92d79cef3396,noise=0.1)",
    "ppo-v1(s42-bf85bd3ac983,noise=0.1)",
    "ppo-v1(s7-000000000000,noise=0.1)",
    "ppo-v1(s1234-82ec47d7215d,noise=0.1)",
]


def test_seed_and_label_of_real_ids():
    assert teacher_seed(IDS[2]) == 42 and teacher_seed("ppo-seed1234") == 1234
    assert teacher_seed(IDS[0]) is None and teacher_seed("ppo-v1(noise=0.1)") is None
    assert [expert_label(i) for i in IDS] == ["scripted", "PPO s2026", "PPO s42", "PPO s7", "PPO s1234"]
    assert expert_label("some-other-expert") == "some-other-expert"


def test_paper_order_is_42_1234_2026_then_other_seeds_then_the_rest():
    # the paper lists its teachers as seeds 42, 1234, 2026 (Table II); alphabetical order would put 1234 first
    order = [expert_label(i) for i in paper_order(IDS + IDS[:2])]
    assert order == ["PPO s42", "PPO s1234", "PPO s2026", "PPO s7", "scripted"]


def test_label_clash_is_rejected_by_name():
    table = label_table(IDS)
    assert list(table["label"])[:3] == ["PPO s42", "PPO s1234", "PPO s2026"]
    with pytest.raises(ValueError, match="share a short label"):
        label_table(["ppo-v1(s42-aaaa,noise=0.1)", "ppo-v1(s42-bbbb,noise=0.3)"])
