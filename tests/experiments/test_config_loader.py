"""experiments.config: shipped configs load; each kind of bad config gets its specific error."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from experiments.config import (
    ActiveConfig,
    CompareConfig,
    ConfigError,
    EvaluationConfig,
    EventsConfig,
    ExperimentConfig,
    apply_overrides,
    canonical_json,
    config_diff,
    config_from_dict,
    config_to_dict,
    from_table,
    load_config,
    load_table,
    parse_override,
)
from experiments.sweep import load_sweep

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted((ROOT / "configs").glob("*.toml"))


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "c.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_every_shipped_config_loads_and_validates(path):
    table = load_table(path)
    assert isinstance(table.get("description"), str) and table["description"], "needs a description"
    if "sweep" in table:
        sweep = load_sweep(path)
        assert len(sweep.configs) >= 2
        for c in sweep.configs:
            assert isinstance(c, ExperimentConfig)
            c.sim_config()
    else:
        c = load_config(path)
        assert isinstance(c, ExperimentConfig)
        assert c.sim_config().actions == c.actions
        # canonical form round-trips exactly
        assert config_from_dict(config_to_dict(c)) == c


def test_shipped_set_is_complete():
    names = {p.name for p in SHIPPED}
    assert {"paper.toml", "five_actions.toml", "full_grid.toml", "smoke.toml"} <= names
    assert any("sweep" in load_table(p) for p in SHIPPED)


def test_paper_config_is_the_papers_experiment():
    c = load_config(ROOT / "configs" / "paper.toml")
    assert c.actions.mode == "sample" and c.actions.n == 90
    assert c.encoding.time_step  # the paper encodes the time step into the symbol
    assert c.events.components[:6] == (
        "flap.x",
        "flap.y",
        "flap.z",
        "flap.roll",
        "flap.pitch",
        "flap.yaw",
    )
    full = load_config(ROOT / "configs" / "full_grid.toml")
    assert (
        full.actions.mode == "grid"
        and len(full.actions.positions) * len(full.actions.speeds) * len(full.actions.angles)
        == 18 * 3 * 61
    )


def test_defaults_and_types(tmp_path):
    c = load_config(
        _write(tmp_path, 'name = "t"\n[scene]\nmass = 1\n[actions]\npositions = [1, 2]\n')
    )
    assert c.scene.mass == 1.0 and isinstance(c.scene.mass, float)  # int accepted for float
    assert c.actions.positions == (1, 2)  # list -> tuple
    assert c.active is None and c.compare is None
    assert c.evaluation == EvaluationConfig()


def test_optional_sections(tmp_path):
    c = load_config(_write(tmp_path, "[active]\nrounds = 2\nseeds = [3]\n[compare]\neps = 0.1\n"))
    assert c.active == ActiveConfig(rounds=2, seeds=(3,))
    assert c.compare == CompareConfig(aalpy=True, eps=0.1)


def test_unknown_key_names_file_key_and_allowed(tmp_path):
    p = _write(tmp_path, "[scene]\nmas = 0.03\n")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    msg = str(e.value)
    assert str(p) in msg and "'scene.mas'" in msg and "mass" in msg and "friction" in msg


def test_unknown_section(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown key 'scenery'.*allowed keys in the top level"):
        load_config(_write(tmp_path, "[scenery]\nmass = 1.0\n"))


def test_wrong_type(tmp_path):
    p = _write(tmp_path, '[scene]\nmass = "heavy"\n')
    with pytest.raises(
        ConfigError, match=r"c\.toml: scene\.mass: expected float, got string 'heavy'"
    ):
        load_config(p)
    with pytest.raises(ConfigError, match=r"report\.dpi: expected int, got bool"):
        load_config(_write(tmp_path, "[report]\ndpi = true\n"))
    with pytest.raises(ConfigError, match=r"actions\.positions\[1\]: expected int, got float"):
        load_config(_write(tmp_path, "[actions]\npositions = [1, 2.5]\n"))
    with pytest.raises(ConfigError, match=r"scene\.position: expected a list of 3 items"):
        load_config(_write(tmp_path, "[scene]\nposition = [0.2, 0.2]\n"))
    with pytest.raises(ConfigError, match=r"scene: expected table"):
        load_config(_write(tmp_path, "scene = 3\n"))


def test_out_of_range_names_file_section_and_range(tmp_path):
    p = _write(tmp_path, "[scene]\nmass = -1.0\n")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    msg = str(e.value)
    assert str(p) in msg and "[scene]" in msg and "mass" in msg and "allowed" in msg
    with pytest.raises(ConfigError, match=r"\[actions\].*contains 99.*\[0, 17\]"):
        load_config(_write(tmp_path, "[actions]\npositions = [99]\n"))
    with pytest.raises(ConfigError, match=r"\[evaluation\].*held_out_fraction.*\[0, 0\.9\]"):
        load_config(_write(tmp_path, "[evaluation]\nheld_out_fraction = 1.5\n"))
    with pytest.raises(ConfigError, match=r"extract\.split: expected one of .all., .weakest."):
        load_config(_write(tmp_path, '[extract]\nsplit = "most"\n'))
    with pytest.raises(ConfigError, match=r"\[events\].*unknown component 'tilt'"):
        load_config(_write(tmp_path, '[events]\nstate = ["x", "tilt"]\n'))
    with pytest.raises(ConfigError, match=r"sample_period.*multiple.*timestep"):  # cross-section
        load_config(_write(tmp_path, "[push]\nsample_period = 0.003\n"))


def test_bad_toml_syntax(tmp_path):
    with pytest.raises(ConfigError, match=r"c\.toml: not valid TOML"):
        load_config(_write(tmp_path, "[scene\nmass = 1\n"))
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")


def test_overrides(tmp_path):
    p = _write(tmp_path, 'name = "t"\n')
    c = load_config(p, ["actions.mode=sample", "actions.n=7", "encoding.angle='bin'", "seed=3"])
    assert (c.actions.mode, c.actions.n, c.encoding.angle, c.seed) == ("sample", 7, "bin", 3)
    assert parse_override("scene.position=[0.1, 0.2, 0]") == (("scene", "position"), [0.1, 0.2, 0])
    assert parse_override('encoding.angle="none"') == (("encoding", "angle"), "none")


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("scene.mass", "missing '='"),
        ("=1", "bad key"),
        ("scene..mass=1", "bad key"),
        ("scene.mass=[1,", "not a TOML value"),
        ("scene.mass=1.2.3", "not a TOML value"),
    ],
)
def test_bad_set_syntax(text, match):
    with pytest.raises(ConfigError, match=match):
        parse_override(text)


def test_bad_set_values_are_validated(tmp_path):
    p = _write(tmp_path, 'name = "t"\n')
    with pytest.raises(ConfigError, match=r"with --set scene\.friction=-2.*\[scene\].*friction"):
        load_config(p, ["scene.friction=-2"])
    with pytest.raises(ConfigError, match=r"unknown key 'scene\.nope'"):
        load_config(p, ["scene.nope=1"])
    with pytest.raises(ConfigError, match=r"seed is a value, not a table"):
        apply_overrides({"seed": 1}, ["seed.x=2"])


@dataclasses.dataclass(frozen=True)
class Inner:
    k: tuple[int, ...] = ()


@dataclasses.dataclass(frozen=True)
class Outer:
    a: float = 0.0
    inner: Inner = dataclasses.field(default_factory=Inner)
    opt: Inner | None = None


def test_from_table_is_generic_and_reusable():
    o = from_table(Outer, {"a": 2, "inner": {"k": [1, 2]}, "opt": {"k": [3]}}, "x.toml", key="top")
    assert o == Outer(2.0, Inner((1, 2)), Inner((3,)))
    with pytest.raises(
        ConfigError,
        match=r"x\.toml: unknown key 'top\.inner\.j'; allowed keys in \[top\.inner\]: k",
    ):
        from_table(Outer, {"inner": {"j": 1}}, "x.toml", key="top")
    with pytest.raises(ConfigError, match=r"top\.inner\.k\[0\]: expected int, got string"):
        from_table(Outer, {"inner": {"k": ["1"]}}, "x.toml", key="top")


def test_events_config_checks():
    # Named components: a bare pose name means the flap's pose.
    assert EventsConfig(state=("z", "roll")).components == ("flap.z", "flap.roll")
    with pytest.raises(ValueError, match="one entry per state component"):
        EventsConfig(state=("x",), scale=(1.0, 2.0))


def test_canonical_json_and_diff(tmp_path):
    p = _write(tmp_path, 'name = "t"\n')
    a = load_config(p)
    b = load_config(p, ["scene.mass=0.05", "actions.mode=sample", "actions.n=5"])
    assert canonical_json(a) == canonical_json(load_config(p))
    assert config_diff(config_to_dict(a), config_to_dict(b)) == [
        "actions.mode",
        "actions.n",
        "scene.mass",
    ]
    c = load_config(p, ["compare.eps=0.1"])
    assert config_diff(config_to_dict(a), config_to_dict(c)) == ["compare"]


def test_diff_names_the_keys_of_a_table_stored_on_one_side():
    # A sweep stores its options only when they differ from the defaults: switching one option
    # names that option, not the table or the options left at their default (None).
    old = {"base": {"name": "t"}}
    new = {"base": {"name": "t"}, "options": {"stages": "extract", "aggregate": None}}
    assert config_diff(old, new) == ["options.stages"]
    assert config_diff(new, old) == ["options.stages"]
    assert config_diff({"a": None}, {}) == []
    assert config_diff({"a": 0}, {}) == ["a"]
    assert config_diff({"a": None}, {"a": {"x": 1}}) == ["a"]


def test_sweep_errors_name_the_combination(tmp_path):
    p = _write(tmp_path, '[sweep]\n"encoding.angle" = ["exact", "sideways"]\n')
    with pytest.raises(ConfigError, match=r"sweep combination 1: encoding\.angle=\"sideways\""):
        load_sweep(p)
    with pytest.raises(ConfigError, match=r"non-empty list"):
        load_sweep(_write(tmp_path, '[sweep]\n"encoding.angle" = "exact"\n'))


def test_cli_help_and_list():
    env_py = sys.executable
    r = subprocess.run(
        [env_py, "-m", "experiments", "--help"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
        check=True,
    )
    assert "--set" in r.stdout and "--force" in r.stdout and "--list" in r.stdout
    r = subprocess.run(
        [env_py, "-m", "experiments", "--list"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
        check=True,
    )
    for p in SHIPPED:
        line = next(ln for ln in r.stdout.splitlines() if ln.startswith(f"configs/{p.name} "))
        assert load_table(p)["description"] in line


def test_the_top_level_help_names_every_command_and_the_run_options():
    from support.cli import run_main

    r = run_main(["--help"])
    assert r.returncode == 0
    description, rest = r.stdout.split("positional arguments:")
    options, epilog = rest.split("usage of the commands:")
    assert all(f"({c})" in " ".join(description.split()) for c in ("run", "rank", "compare"))
    assert "(results)" in " ".join(description.split())
    assert "  --list " in options
    run_usage = " ".join(epilog.split("python -m experiments --list")[0].split())
    assert "[--workers N | --scheduler ADDRESS]" in run_usage


def test_the_tasks_benchmark_help_is_its_whole_description():
    r = subprocess.run(
        [sys.executable, "benchmarks/bench_tasks.py", "--help"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
        check=True,
    )
    assert "the speed-up a cluster of more workers\nwould give on this run's tasks." in r.stdout
    assert "--workers N [N ...]  local worker counts" in r.stdout


def test_extends_merges_tables_key_by_key(tmp_path):
    (tmp_path / "base.toml").write_text(
        'name = "base"\ndescription = "b"\n[actions]\nmode = "sample"\nn = 12\nseed = 3\n'
        "[extract]\npatience = 4\n"
    )
    (tmp_path / "child.toml").write_text(
        'extends = "base.toml"\nname = "child"\n[actions]\nn = 20\n[compare]\neps = 0.2\n'
    )
    c = load_config(tmp_path / "child.toml")
    assert c.name == "child" and c.description == "b"
    assert (c.actions.mode, c.actions.n, c.actions.seed) == ("sample", 20, 3)
    assert c.extract.patience == 4 and c.compare is not None and c.compare.eps == 0.2
    (tmp_path / "a.toml").write_text('extends = "b.toml"\n')
    (tmp_path / "b.toml").write_text('extends = "a.toml"\n')
    with pytest.raises(ConfigError, match="cycle"):
        load_config(tmp_path / "a.toml")
    (tmp_path / "c.toml").write_text('extends = "missing.toml"\n')
    with pytest.raises(ConfigError, match=r"c\.toml: extends = 'missing\.toml': no file"):
        load_config(tmp_path / "c.toml")


def test_extends_and_the_command_line_find_shipped_configs_from_anywhere(tmp_path, monkeypatch):
    """A config of one's own outside configs/ can extend a shipped config by its name (the
    empty-file error suggests exactly that), and the command line takes a shipped config's
    name, so the names --list prints work from any directory."""
    from experiments.cli import config_path, list_configs

    mine = tmp_path / "mine.toml"
    mine.write_text('extends = "smoke.toml"\nname = "mine"\n')
    c = load_config(mine)
    assert c.name == "mine" and c.actions == load_config(ROOT / "configs" / "smoke.toml").actions
    monkeypatch.chdir(tmp_path)
    for arg in ("smoke", "smoke.toml"):
        assert config_path(arg) == ROOT / "configs" / "smoke.toml"
    assert config_path("mine.toml") == Path("mine.toml")  # a file here comes first
    assert config_path("nope.toml") == Path("nope.toml")  # load() names it in its error
    assert config_path("sub/smoke.toml") == Path("sub/smoke.toml")  # a path is never redirected
    assert {n for n, _ in list_configs()} >= {"smoke.toml", "paper.toml"}


def test_literal_modes_name_the_allowed_values(tmp_path):
    with pytest.raises(ConfigError, match=r"report\.automaton.*'mealy', 'moore'"):
        load_config(_write(tmp_path, '[report]\nautomaton = "petri"\n'))
    with pytest.raises(ConfigError, match=r"active\.strategies\[0\].*'uncertainty', 'random'"):
        load_config(_write(tmp_path, '[active]\nstrategies = ["greedy"]\n'))


def test_one_loader_for_every_package():
    """mjx_polyflap's ScenarioConfig.from_dict goes through the same loader (typed_config.from_table) as
    the experiment files: the same checks, the same errors naming the dotted key."""
    import mjx_polyflap as mp
    import typed_config

    assert ConfigError is typed_config.ConfigError and from_table is typed_config.from_table
    cfg = mp.ScenarioConfig(scene=mp.SceneConfig(fold_angle_deg=110.0))
    assert mp.ScenarioConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError, match=r"scene\.fold_angle_deg: expected float, got string"):
        mp.ScenarioConfig.from_dict({"scene": {"fold_angle_deg": "90"}})
    with pytest.raises(ConfigError, match=r"unknown key 'sceen'"):
        mp.ScenarioConfig.from_dict({"sceen": {}})


@pytest.mark.parametrize(
    "text", ["", "\n  \n", "# only a comment\n"], ids=["empty", "blank", "comment"]
)
def test_an_empty_config_file_is_an_error_naming_it(tmp_path, text):
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=rf"^{p}: empty config file"):
        load_config(p)


def test_a_binary_config_file_is_an_error_naming_it(tmp_path):
    p = tmp_path / "c.toml"
    p.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(ConfigError, match=rf"^{p}: not a text file"):
        load_table(p)


SMALL = """name = "t"
[actions]
mode = "list"
actions = [[4, 2, 90], [7, 2, 90], [13, 2, 90]]
[evaluation]
folds = 3
"""


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        (["evaluation.folds=4"], "evaluation.folds"),
        (["actions.actions=[[4, 2, 90]]"], "evaluation.folds"),
        (["push.sample_period=10.0"], "push.sample_period"),
    ],
)
def test_configs_that_cannot_run_are_refused_before_simulating(tmp_path, overrides, key):
    """More folds than listed actions, or a sample period longer than the shortest push: a
    ConfigError naming the key at load time, not a crash after the simulation."""
    p = _write(tmp_path, SMALL)
    load_config(p)  # as many folds as pushes is fine
    with pytest.raises(ConfigError, match=rf"{key}: "):
        load_config(p, overrides)


def test_the_report_description_names_the_runs_own_overrides(tmp_path):
    """A ``--set actions.n=30 --set encoding.angle="bin"`` run of the paper config (its
    description: "90 sampled actions", "input = (speed, time step)") names both overrides beside
    the description, and so does a config of another name that extends the paper config and
    inherits its description; the shipped config itself, and a description of the user's own,
    are kept as they are. The sweep and active-learning reports say the same."""
    from experiments.config import run_description
    from experiments.report.sweep import sweep_markdown
    from experiments.sweep import load_sweep

    paper = ROOT / "configs" / "paper.toml"
    assert "90 sampled actions" in load_config(paper).description
    text = run_description(load_config(paper, ["actions.n=30", 'encoding.angle="bin"']))
    assert text.startswith(load_config(paper).description)
    assert (
        "This run differs from `configs/paper.toml` in `actions.n` = 30 (the config: 90), " in text
    )
    assert '`encoding.angle` = "bin" (the config: "none")' in text
    for name in ("paper.toml", "smoke.toml"):
        shipped = load_config(ROOT / "configs" / name)
        assert run_description(shipped) == shipped.description
    own = tmp_path / "paper.toml"  # the shipped name, a description of the user's own
    own.write_text('name = "paper"\ndescription = "mine"\n[actions]\nmode = "sample"\nn = 12\n')
    assert run_description(load_config(own)) == "mine"
    small = tmp_path / "small.toml"  # another name, the paper's description inherited
    small.write_text(f'extends = "{paper}"\nname = "small"\n[actions]\nn = 12\n')
    assert run_description(load_config(small)).endswith(
        "This run differs from `configs/paper.toml` in `actions.n` = 12 (the config: 90)."
    )
    sweep = load_sweep(ROOT / "configs" / "reproduce.toml", ["actions.n=12"])
    assert "in `actions.n` = 12 (the config: 90)" in sweep_markdown(sweep, [], seconds=1.0)


def test_the_report_says_how_many_input_symbols_recur():
    """The encoding paragraph follows the run's counts: every symbol in one push, most of them
    (the 67 % of a smoke run with the angle in the symbol), or symbols that recur."""
    from types import SimpleNamespace

    from experiments.report.markdown import _encoding_text

    config = load_config(ROOT / "configs" / "smoke.toml")

    def text(one, observed=42):
        ev = SimpleNamespace(
            n_inputs_observed=observed,
            n_symbols_in_one_push_only=one,
            n_input_symbols=100,
            mean_pushes_per_symbol=2.0,
        )
        return _encoding_text(config, ev, [])

    assert "Every input symbol occurs in one push only" in text(42)
    assert "Most input symbols (67 %) occur in one push only" in text(28)
    assert "Symbols recur across pushes" in text(5) and "Most" not in text(5)


def test_a_run_that_differs_only_in_report_settings_is_described_as_shipped():
    from experiments.config import SHIPPED_CONFIGS, run_description

    path = SHIPPED_CONFIGS / "paper.toml"
    shipped = load_config(path)
    assert run_description(load_config(path, ["report.frame_push=0"])) == shipped.description
    assert "actions.n" in run_description(load_config(path, ["actions.n=30"]))
