"""The shipped active-learning and comparison configs load, and compare.toml stays paper.toml + [compare]."""

from pathlib import Path

from experiments.config import config_diff, config_to_dict, load_config

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def test_active_config_loads_with_a_pool_large_enough():
    c = load_config(CONFIGS / "active.toml")
    assert c.active is not None and len(c.active.seeds) >= 5
    assert set(c.active.strategies) == {"uncertainty", "random"}
    pool = len(c.actions.positions) * len(c.actions.speeds) * len(c.actions.angles)
    held = round(c.evaluation.held_out_fraction * pool)
    assert pool - held >= c.active.initial_pushes + c.active.rounds * c.active.batch_size


def test_compare_config_is_the_paper_config_plus_aalpy():
    compare = load_config(CONFIGS / "compare.toml")
    paper = load_config(CONFIGS / "paper.toml")
    assert compare.compare is not None and compare.compare.aalpy
    diff = config_diff(config_to_dict(compare), config_to_dict(paper))
    assert set(diff) <= {"name", "description", "compare"}, diff
