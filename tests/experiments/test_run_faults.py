"""A run directory's fault matrix: each damage to a finished smoke run, then the CLI on it again.

Every damaged file is either computed again (one warning line naming it, and the run ends with
the undamaged run's machine.json and evaluation.json byte for byte) or refused (exit 2, one
error line naming the file and the fix). No traceback reaches the user in either case. The runs
go through the CLI's ``main`` in this process (``support.cli.run_main``: its compiled functions
stay warm); Ctrl-C goes to a real subprocess.
"""

from __future__ import annotations

import io
import json
import resource
import shutil
import signal
import types
from collections.abc import Callable
from pathlib import Path

import pytest
from support.cli import SMOKE, cli_env, run_and_interrupt, run_cli, run_main

import cryssmex_jax as cx
from experiments.stages import extract as extract_stage

# No frame rendering: the report stage, redone by many cases, stays short. The reference below
# is run with the same flag, so the stored config matches.
ARGS = ["run", str(SMOKE), "--set", "report.render_frame=false"]
RESULTS = ("machine.json", "evaluation.json")
REPORT = ("summary.json", "report.md", "report.html")


@pytest.fixture(scope="module")
def reference(smoke, tmp_path_factory) -> Path:
    """The shared smoke run with the report redone without frames: the undamaged run."""
    ref = tmp_path_factory.mktemp("faults") / "ref"
    shutil.copytree(smoke[1], ref)
    r = run_main([*ARGS, "--out", str(ref)])
    assert r.returncode == 0, r.stderr[-2000:]
    return ref


def _copy(reference: Path, tmp_path: Path) -> Path:
    out = tmp_path / "run"
    shutil.copytree(reference, out)
    return out


def _clean(err: str) -> None:
    assert "Traceback" not in err and "unexpected" not in err, err[-3000:]


def _lines(err: str, prefix: str) -> list[str]:
    return [ln for ln in err.replace("\r", "\n").splitlines() if ln.startswith(prefix)]


def _same_results(out: Path, reference: Path, names: tuple[str, ...] = RESULTS) -> None:
    for name in names:
        assert (out / name).read_bytes() == (reference / name).read_bytes(), name


def _write(name: str, data: str) -> Callable[[Path], None]:
    return lambda out: (out / name).write_text(data)


def _fold_machine(out: Path) -> None:
    shutil.copy(out / "folds" / "0" / "machine.json", out / "machine.json")


# Recomputed files whose bytes hold timings or a zip's time stamps.
NOT_BYTE_EQUAL = ("timings.json", "summary.json", "dataset.npz")
RECOMPUTED = {
    "machine.json garbage": ("machine.json", _write("machine.json", "garbage\n")),
    "machine.json empty": ("machine.json", _write("machine.json", "")),
    "machine.json wrong keys": ("machine.json", _write("machine.json", '{"n_states": 3}\n')),
    "machine.json of a fold": ("machine.json", _fold_machine),
    "events.json not JSON": ("events.json", _write("events.json", '{"train": [0, 1')),
    "extraction.json not JSON": ("extraction.json", _write("extraction.json", "\x00\x01")),
    "evaluation.json not JSON": ("evaluation.json", _write("evaluation.json", "[")),
    "evaluation.json a list": ("evaluation.json", _write("evaluation.json", "[1]")),
    "machine.json altered": (
        "machine.json",
        lambda out: (out / "machine.json").write_text(
            (out / "machine.json").read_text().replace('"dim"', '"dim" ', 1)
        ),
    ),
    "fold scores not JSON": ("folds/0/scores.json", _write("folds/0/scores.json", "nope")),
    "fold machine garbage": ("folds/0/machine.json", _write("folds/0/machine.json", "\x8f")),
    "fold machine of another fold": (
        "folds/0/machine.json",
        lambda out: shutil.copy(out / "folds/1/machine.json", out / "folds/0/machine.json"),
    ),
    "summary.json not JSON": ("summary.json", _write("summary.json", "")),
    "timings.json not JSON": ("timings.json", _write("timings.json", "{1}")),
    "dataset.npz garbage": ("dataset.npz", _write("dataset.npz", "PK not a zip")),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(RECOMPUTED))
def test_a_damaged_result_is_recomputed_with_one_warning_naming_it(reference, tmp_path, case):
    name, damage = RECOMPUTED[case]
    out = _copy(reference, tmp_path)
    damage(out)
    r = run_main([*ARGS, "--out", str(out)])
    assert r.returncode == 0, r.stderr[-3000:]
    _clean(r.stderr)
    warnings = _lines(r.stderr, "warning:")
    assert len(warnings) == 1 and str(out / name) in warnings[0], r.stderr[-3000:]
    assert (out / name).is_file()
    _same_results(out, reference, RESULTS if name in NOT_BYTE_EQUAL else (*RESULTS, name))
    if name == "machine.json":  # the report is redrawn from the run's own machine
        _same_results(out, reference, ("states.json", "machine.dot"))
        summary = json.loads((out / "summary.json").read_text())
        assert summary["n_states"] == json.loads((out / "machine.json").read_text())["n_states"]


@pytest.mark.slow
def test_a_damaged_checkpoint_step_is_one_warning_line_and_the_rest_recomputes(reference, tmp_path):
    """The library's warning (a step it falls back from) is the CLI's own line, not a logging
    record glued to a progress bar."""
    out = _copy(reference, tmp_path)
    steps = sorted(int(p.name) for p in (out / "checkpoints").iterdir() if p.name.isdigit())
    last = out / "checkpoints" / str(steps[-1])
    (last / "meta" / "metadata").write_bytes(b"\xc7 not JSON")
    (out / "machine.json").unlink()
    r = run_main([*ARGS, "--out", str(out)])
    assert r.returncode == 0, r.stderr[-3000:]
    _clean(r.stderr)
    assert "WARNING:" not in r.stderr, r.stderr[-3000:]
    warnings = _lines(r.stderr, "warning:")
    assert len(warnings) == 1 and str(last) in warnings[0], r.stderr[-3000:]
    _same_results(out, reference, (*RESULTS, "machine.json"))


def _refused(r, name: str) -> None:
    _clean(r.stderr)
    assert r.returncode == 2, r.stderr[-3000:]
    errors = _lines(r.stderr, "error:")
    assert len(errors) == 1 and name in errors[0], r.stderr[-3000:]


@pytest.mark.slow
def test_a_damaged_config_json_is_refused_naming_it_and_debug_shows_the_traceback(
    reference, tmp_path
):
    out = _copy(reference, tmp_path)
    (out / "config.json").write_text('{"name": ')
    r = run_main([*ARGS, "--out", str(out)])
    _refused(r, str(out / "config.json"))
    assert "--force" in r.stderr
    r = run_main([*ARGS, "--out", str(out), "--debug"])
    assert r.returncode == 2 and "Traceback" in r.stderr


@pytest.mark.slow
def test_a_deleted_config_json_is_refused_and_force_starts_over(reference, tmp_path):
    out = _copy(reference, tmp_path)
    (out / "config.json").unlink()
    _refused(run_main([*ARGS, "--out", str(out)]), str(out / "config.json"))
    r = run_main([*ARGS, "--out", str(out), "--force"])
    assert r.returncode == 0, r.stderr[-3000:]
    _clean(r.stderr)
    assert "--force: removing the previous run" in r.stderr
    _same_results(out, reference)


def test_an_out_under_a_file_or_an_unwritable_lock_is_refused_naming_it(tmp_path, monkeypatch):
    (tmp_path / "file").write_text("x")
    _refused(run_main([*ARGS, "--out", str(tmp_path / "file" / "run")]), str(tmp_path / "file"))

    import experiments.rundir

    real_open = experiments.rundir.os.open

    def read_only(path, *a, **k):  # what a read-only directory answers (root ignores chmod)
        if str(path).endswith(".lock"):
            raise PermissionError(13, "Permission denied", str(path))
        return real_open(path, *a, **k)

    monkeypatch.setattr(experiments.rundir.os, "open", read_only)
    _refused(run_main([*ARGS, "--out", str(tmp_path / "ro")]), str(tmp_path / "ro" / ".lock"))


def test_a_write_error_names_the_file_asked_for_not_its_temporary(tmp_path):
    from experiments import _io

    target = tmp_path / "summary.json"

    def refused(tmp):
        raise PermissionError(13, "Permission denied", str(tmp))

    with pytest.raises(PermissionError) as e:
        _io.write_with(target, refused)
    assert e.value.filename == str(target)
    assert list(tmp_path.iterdir()) == []


def test_rank_into_a_path_under_a_file_names_it_and_offers_no_resume(reference, tmp_path):
    (tmp_path / "file").write_text("x")
    r = run_main(["rank", str(reference), "--out", str(tmp_path / "file" / "u.png")])
    assert r.returncode == 1, r.stderr
    assert r.stderr.strip() == (
        f"error: {tmp_path / 'file'}: a file stands where a directory is needed "
        "(choose another path)"
    )


@pytest.mark.parametrize(
    ("sig", "status", "line"),
    [(signal.SIGINT, 130, "interrupted\n"), (signal.SIGTERM, 143, "terminated\n")],
    ids=["ctrl-c", "sigterm"],
)
def test_a_stop_signal_while_the_cli_starts_is_one_line(sig, status, line):
    import time

    t0 = time.monotonic()  # importing the CLI (JAX, MuJoCo) takes seconds; 0.3 s is within it
    r = run_and_interrupt(
        [str(SMOKE)], cli_env(), lambda _: time.monotonic() - t0 > 0.3, 60, sig=sig
    )
    assert (r.returncode, r.stderr) == (status, line)


def test_output_cut_off_by_a_closed_pipe_is_no_error():
    import subprocess
    import sys

    from support.cli import ROOT

    cli = subprocess.Popen(
        [sys.executable, "-m", "experiments", "--list"],
        cwd=ROOT,
        env=cli_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    cli.stdout.close()  # as `| head -0` does
    with cli.stderr:
        err = cli.stderr.read().decode()
    assert cli.wait(timeout=120) == 0 and err == "", err


@pytest.mark.slow
def test_a_file_size_limit_mid_run_is_one_line_and_the_rerun_recovers(reference, tmp_path):
    """A write that fails (a full disk, a file-size limit): exit 1 naming the file; the rerun
    ends with the undamaged results."""
    out = _copy(reference, tmp_path)
    for name in ("machine.json", "extraction.json", "evaluation.json", *REPORT):
        (out / name).unlink()
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (32_000, hard))  # evaluation.json is larger
    try:
        r = run_main([*ARGS, "--out", str(out)])
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    _clean(r.stderr)
    assert r.returncode == 1, r.stderr[-3000:]
    errors = _lines(r.stderr, "error:")
    assert (
        len(errors) == 1 and str(out / "evaluation.json") in errors[0] and "rerun" in errors[0]
    ), r.stderr
    assert not list(out.glob(".tmp-*"))
    r = run_main([*ARGS, "--out", str(out)])
    assert r.returncode == 0, r.stderr[-3000:]
    _same_results(out, reference)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("sig", "status", "line"),
    [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")],
    ids=["ctrl-c", "sigterm"],
)
def test_a_stop_signal_ends_in_one_line_and_the_rerun_resumes(
    reference, tmp_path, sig, status, line
):
    """Ctrl-C, and the SIGTERM a batch system sends at its time limit: one line, then resume."""
    out = _copy(reference, tmp_path)
    for name in REPORT:
        (out / name).unlink()
    r = run_and_interrupt(
        [*ARGS, "--out", str(out)], cli_env(), lambda err: "evaluate: already done" in err, sig=sig
    )
    assert r.returncode == status, r.stderr[-3000:]
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    assert r.stderr.rstrip().splitlines()[-1] == f"{line}; rerun to resume"
    r = run_main([*ARGS, "--out", str(out)])
    assert r.returncode == 0, r.stderr[-3000:]
    assert (out / "report.md").is_file()
    _same_results(out, reference)


# Commands that send Ctrl-C to their own process inside code where Python would raise the
# KeyboardInterrupt and drop it ("Exception ignored in ..."), and then go on for 30 s: a
# callback of the garbage collector (as JAX's own gc callback is) and a finalizer run outside
# any collection. Each such piece of code prints what became of the interrupt there. (The
# command then sleeps: a loop that spends most of its time collecting, with JAX's slow gc
# callback, would see every signal again inside a collection.)
INTERRUPTED_INSIDE = """
import gc, os, signal, sys, time
from experiments.cli import _guarded

def interrupt_here(where):
    try:  # os.kill runs the handler at once, in this code
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(10**6):
            pass
        print("no interrupt in the " + where, file=sys.stderr)
    except KeyboardInterrupt:
        print("raised in the " + where, file=sys.stderr)
        raise

fired = []

def callback(phase, info):
    if phase == "start" and not fired:
        fired.append(1)
        interrupt_here("collector")

class Finalized:
    def __del__(self):
        interrupt_here("finalizer")

def command(args):
    if sys.argv[1] == "collector":
        gc.callbacks.append(callback)
        gc.collect()
    else:
        Finalized()  # no reference left: its finalizer runs now, not in a collection
    t0 = time.monotonic()
    while time.monotonic() - t0 < 30:
        time.sleep(0.01)
    return 0

sys.exit(_guarded(command, None, False))
"""


@pytest.mark.parametrize(
    "where, there",
    [
        ("collector", "no interrupt in the collector"),  # it waits for the next one
        ("finalizer", "raised in the finalizer"),  # dropped there, and sent again
    ],
)
def test_an_interrupt_where_python_would_drop_it_still_ends_the_command(where, there):
    r = run_cli([], cli_env(), 60, python_args=["-c", INTERRUPTED_INSIDE, where])
    assert there in r.stderr, r.stderr
    assert r.returncode == 130, r.stderr
    assert "Traceback" not in r.stderr and "Exception ignored" not in r.stderr, r.stderr
    assert r.stderr.rstrip().splitlines()[-1] == "interrupted; rerun to resume"


# A command interrupted inside code run from a string (exec or eval of text, as a dataclass's
# generated methods or a namedtuple are): CPython marks the interpreter, and under `python -m`
# it then ends by sending itself SIGINT, although the command caught the interrupt.
INTERRUPT_IN_EXEC = """
import sys
from experiments.cli import _guarded

def command(args):
    exec("import os, signal\\nos.kill(os.getpid(), signal.SIGINT)\\nfor _ in range(10**7): pass")
    return 0

sys.exit(_guarded(command, None, False))
"""


def test_an_interrupt_in_code_run_from_a_string_ends_with_status_130(tmp_path):
    (tmp_path / "interrupted_in_exec.py").write_text(INTERRUPT_IN_EXEC)
    r = run_cli([], cli_env(), 60, python_args=["-m", "interrupted_in_exec"], cwd=tmp_path)
    assert r.returncode == 130, r.stderr  # -2: killed by its own SIGINT
    assert r.stderr.rstrip().splitlines()[-1] == "interrupted; rerun to resume"


BAD_CONFIGS = {
    "binary": (lambda p: p.write_bytes(bytes(range(256)) * 8), [], "not a text file"),
    "empty": (lambda p: p.write_text(""), [], "empty config file"),
    "folds > pushes": (
        lambda p: shutil.copy(SMOKE, p),
        ["--set", "evaluation.folds=7"],
        "evaluation.folds",
    ),
    "folds too small to choose settings": (
        lambda p: shutil.copy(SMOKE, p),
        ["--set", "actions.actions=[[4,2,90],[7,2,90]]", "--set", "evaluation.folds=2"],
        "leaves 1 training push, too few",
    ),
    "sample period > push": (
        lambda p: shutil.copy(SMOKE, p),
        ["--set", "push.sample_period=5.0"],
        "push.sample_period",
    ),
}


@pytest.mark.parametrize("case", list(BAD_CONFIGS))
def test_a_bad_config_file_is_one_line_before_simulating(tmp_path, case):
    write, flags, what = BAD_CONFIGS[case]
    path = tmp_path / "c.toml"
    write(path)
    r = run_main(["run", str(path), *flags, "--out", str(tmp_path / "run")])
    _refused(r, what)
    assert str(path) in r.stderr and "simulate" not in r.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_a_bad_flag_value_is_a_usage_error(reference):
    r = run_main(["compare", str(reference), "--eps", "0"])
    assert r.returncode == 2 and "--eps: 0 is not in (0, 2]" in r.stderr
    _clean(r.stderr)


def test_a_misspelt_command_and_a_rank_picture_that_is_no_png_are_usage_errors(tmp_path):
    """ "rnak RUN" names the unknown command and the one meant (it was taken for a config file
    and failed on RUN), and ``rank --out x.txt`` is refused before anything is written (it wrote
    a PNG named x.txt)."""
    r = run_main(["rnak", str(tmp_path)])
    assert r.returncode == 2 and "unknown command 'rnak' (did you mean 'rank'?)" in r.stderr
    r = run_main(["rank", str(tmp_path), "--out", str(tmp_path / "x.txt")])
    assert r.returncode == 2 and "ending in .png" in r.stderr and not (tmp_path / "x.txt").exists()
    _clean(r.stderr)


@pytest.mark.parametrize("command", ["rank", "compare"])
def test_rank_and_compare_on_a_sweep_directory_name_its_members(tmp_path, command):
    """A sweep's root holds no experiment: the error says so and names member directories to
    pass, instead of asking for the extract stage; one whose sweep.json is not written yet
    (its first members still running) is told apart by its config."""
    from experiments import load_config
    from experiments.config import canonical_json

    sweep = tmp_path / "sw"
    for member in ("00", "01", "02", "03", "04"):
        (sweep / member).mkdir(parents=True)
    base = json.loads(canonical_json(load_config(SMOKE)))
    (sweep / "config.json").write_text(json.dumps({"base": base, "sweep": {"seed": ["0"]}}))
    r = run_main([command, str(sweep)])
    _refused(r, f"RUN_DIR {sweep}: a sweep directory; pass one of its members' run directories")
    assert f"({sweep / '00'}, {sweep / '01'}, {sweep / '02'} and 2 more)" in r.stderr
    assert "dataset.npz" not in r.stderr
    (sweep / "sweep.json").write_text(json.dumps({"keys": ["seed"], "rows": []}))
    assert "a sweep directory" in run_main([command, str(sweep)]).stderr


def test_a_worker_draws_no_bars(monkeypatch):
    """TQDM_DISABLE, which the Dask worker plugin sets after tqdm was imported, turns the bars
    off (tqdm itself reads the variable only at import)."""
    err = io.StringIO()
    monkeypatch.setattr(extract_stage.sys, "stderr", err)
    monkeypatch.setenv("TQDM_DISABLE", "1")
    progress, close = extract_stage.progress_bar(extract_stage.ExperimentConfig(), None)
    progress(cx.IterationRecord(3, 4, 1.0, 2.0, 0))
    close()
    assert err.getvalue() == ""
    monkeypatch.setenv("TQDM_DISABLE", "0")
    progress, close = extract_stage.progress_bar(extract_stage.ExperimentConfig(), None)
    close()
    assert "extract" in err.getvalue()


def test_the_extraction_bar_counts_iterations_and_ends_on_the_stop_reason(monkeypatch):
    """No total (an extraction stops long before max_iterations); the count is the iteration,
    also when resumed past the first; the last line names the stop reason."""
    err = io.StringIO()
    monkeypatch.setattr(extract_stage.sys, "stderr", err)
    seen = []
    progress, close = extract_stage.progress_bar(extract_stage.ExperimentConfig(), seen.append)
    for i in (3, 4):
        progress(cx.IterationRecord(i, i + 1, 1.0, 2.0, 0))
    machine = types.SimpleNamespace(n_states=5, n_inputs=2, n_outputs=2, is_deterministic=False)
    history = (cx.IterationRecord(4, 5, 1.0, 2.0, n_nondeterministic=3, n_noise=40),)

    def result(reason):
        return cx.ExtractResult(machine, True, reason, history, iterations=4)

    close(result("no split possible"))
    last = err.getvalue().replace("\r", "\n").strip().splitlines()[-1]
    assert last.startswith("extract: 4it") and "/" not in last.split("[")[0], last
    assert "|Q|=5, stopped: no split possible" in last
    assert [r.iteration for r in seen] == [3, 4]
    # "deterministic" with stochastic pairs left below the split floor says so, as the report does
    extract_stage.progress_bar(extract_stage.ExperimentConfig(), None)[1](result("deterministic"))
    last = err.getvalue().replace("\r", "\n").strip().splitlines()[-1]
    assert "stopped: deterministic up to the noise rule: 40 events on 3 stochastic" in last


def test_a_python_warning_is_one_line_without_its_source(capsys):
    import warnings

    from experiments.cli import _one_line_warning

    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = _one_line_warning
        warnings.warn("1 push is excluded", stacklevel=1)
    assert capsys.readouterr().err == "warning: 1 push is excluded\n"


@pytest.mark.filterwarnings("default:.*out of the arm's reach:UserWarning")
def test_exclusions_that_leave_a_fold_too_few_pushes_are_one_line_after_simulating(tmp_path):
    """Every action out of reach, then (the same --out, another config) too few for the folds:
    each one error line, and the directory left without a file of the refused config (an
    empty dataset.npz, a config.json that would refuse the corrected config)."""
    out = tmp_path / "r"
    r = run_main([str(SMOKE), "--out", str(out), "--set", "push.distance=1.0"])
    _clean(r.stderr)
    assert r.returncode == 2, r.stderr[-3000:]
    (error,) = _lines(r.stderr, "error:")
    assert "every one of the 6 actions is excluded (unreachable)" in error, error
    assert [p.name for p in out.iterdir()] == [".lock"]
    # 4 of the smoke config's 6 actions are out of reach at this distance: 2 pushes, 2 folds
    r = run_main([str(SMOKE), "--out", str(out), "--set", "push.distance=0.6"])
    _clean(r.stderr)
    assert r.returncode == 2, r.stderr[-3000:]
    (error,) = _lines(r.stderr, "error:")
    assert "too few" in error and "4 actions excluded" in error, error
    assert [p.name for p in out.iterdir()] == [".lock"]


def test_an_import_that_ctrl_c_cut_short_is_an_interrupt(capsys):
    # pybind11 turns an exception in a module's init into ImportError("initialization failed")
    from experiments.cli import _one_line

    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as k:
            raise ImportError("initialization failed") from k
    except ImportError as e:
        assert _one_line(e, False) == 130
    assert capsys.readouterr().err == "interrupted; rerun to resume\n"
