"""The shipped active-learning and comparison configs load, and compare.toml stays paper.toml + [compare]."""

from pathlib import Path

from experiments.config import config_diff, config_to_dict, load_config

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def test_active_configs_load_with_a_pool_large_enough():
    for name, strategies in (
        ("active.toml", {"information_gain", "uncertainty", "random", "stratified", "farthest"}),
        ("active_full_grid.toml", {"information_gain", "random", "stratified", "farthest"}),
    ):
        c = load_config(CONFIGS / name)
        assert c.active is not None and len(c.active.seeds) >= 30, name
        assert set(c.active.strategies) == strategies, name
        assert c.active.horizon in c.evaluation.horizons, name
        pool = len(c.actions.positions) * len(c.actions.speeds) * len(c.actions.angles)
        held = round(c.evaluation.held_out_fraction * pool)
        assert pool - held >= c.active.initial_pushes + c.active.rounds * c.active.batch_size
    grid = load_config(CONFIGS / "active_full_grid.toml")
    full = load_config(CONFIGS / "full_grid.toml")
    assert grid.sim_config() == full.sim_config()  # the full grid's dataset is reusable


def test_compare_config_is_the_paper_config_plus_aalpy():
    compare = load_config(CONFIGS / "compare.toml")
    paper = load_config(CONFIGS / "paper.toml")
    assert compare.compare is not None and compare.compare.aalpy
    diff = config_diff(config_to_dict(compare), config_to_dict(paper))
    assert set(diff) <= {"name", "description", "compare"}, diff


def test_reproduce_config_is_the_issue_grid_on_the_paper_pushes():
    from experiments.sweep import load_sweep

    s = load_sweep(CONFIGS / "reproduce.toml")
    assert s.stages == "extract" and s.aggregate == "actions.seed"
    assert len(s.configs) == 5 * 4 * 2 * 5
    assert {c.actions.seed for c in s.configs} == {0, 1, 2, 3, 4}
    assert {(c.encoding.speed, c.encoding.time_step) for c in s.configs} == {
        (True, True),
        (True, False),
        (False, True),
        (False, False),
    }
    assert {c.extract.merge for c in s.configs} == {"support", "output"}
    dims = sorted({len(c.events.components) for c in s.configs})
    assert dims == [6, 12, 15, 16, 17]
    paper = load_config(CONFIGS / "paper.toml")
    # the cumulative states, and paper.toml's own state beside them
    assert paper.events.components in {c.events.components for c in s.configs}
    for c in s.configs:
        assert (c.actions.mode, c.actions.n) == (paper.actions.mode, paper.actions.n)
        assert c.push == paper.push and c.scene == paper.scene and c.labels == paper.labels
        assert c.events.components[:6] == paper.events.components[:6]


def test_generalise_config_is_the_full_grid_and_its_peers_on_every_split_kind():
    from experiments.evaluate.splits import SPLIT_KINDS

    gen = load_config(CONFIGS / "generalise.toml")
    grid = load_config(CONFIGS / "full_grid.toml")
    assert gen.evaluation.split_kinds == SPLIT_KINDS
    assert gen.compare is not None and set(gen.compare.peer_keys) == {"ioalergia", "lstm", "gru"}
    diff = config_diff(config_to_dict(gen), config_to_dict(grid))
    assert {k.split(".")[0] for k in diff} <= {"name", "description", "evaluation", "compare"}
    assert {k for k in diff if k.startswith("evaluation.")} == {"evaluation.split"}, diff
