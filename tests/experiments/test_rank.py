"""`rank`: every grid action starts from its own first frame, so the ranking tells apart what the
machine's start cells tell apart."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from support.machines import HandMachine

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments.config import EventsConfig
from experiments.events import state_frames
from experiments.rank import _symbol_note, grid_uncertainty, start_states

# one of each kind: resting pose, velocity, finger position and orientation (IK), joint, motor
# features, previous output, time
EVERY_KIND = (
    "flap.x",
    "flap.tilt",
    "flap.vx",
    "finger.x",
    "finger.y",
    "finger.z",
    "finger.roll",
    "finger.pitch",
    "joint.J2",
    "finger.vz",
    "motor.start_x",
    "motor.start_z",
    "motor.speed",
    "motor.angle",
    "output.no_movement",
    "output.tilts_over",
    "push.time",
)


def test_an_action_of_the_dataset_starts_from_its_recorded_first_frame(smoke):
    _, out, _ = smoke
    ds = mp.load_dataset(out / "dataset.npz")
    events = EventsConfig(state=EVERY_KIND)
    recorded = np.stack([state_frames(ds, events, i)[0] for i in range(len(ds))])
    np.testing.assert_allclose(start_states(ds, events, ds.actions), recorded, rtol=0, atol=1e-9)


def test_start_states_differ_by_the_actions_finger_start_and_angle(smoke):
    _, out, _ = smoke
    ds = mp.load_dataset(out / "dataset.npz")
    events = EventsConfig(state=("flap.z", "finger.x", "finger.z", "motor.speed", "motor.angle"))
    acts = mp.Actions.from_list([(4, 2, 70), (4, 2, 110), (7, 2, 70)])
    s = start_states(ds, events, acts)
    assert np.all(s[:, 0] == ds.poses[0, 0, 2])  # every push starts from the resting polyflap
    assert s[0, 4] < s[1, 4]  # angle 70° < 110°, z-scored with the dataset's mean and sd
    assert s[0, 2] < s[2, 2]  # position 7 (top) starts higher than 4 (centre)
    np.testing.assert_array_equal(s[0, :4], s[1, :4])  # only the angle differs


def _angle_machine(n_inputs: int, column: int) -> HandMachine:
    """Two states split by the sign of state component ``column``: state 0 outputs "no movement"
    or "moves forwards" (3 : 1) on every symbol, state 1 "tilts over" for sure."""
    rows = [(0, x, 2, 0, 3) for x in range(n_inputs)] + [(0, x, 4, 0, 1) for x in range(n_inputs)]
    rows += [(1, x, 1, 1, 2) for x in range(n_inputs)]
    v0, v1 = np.zeros((1, 2)), np.zeros((1, 2))
    v0[0, column], v1[0, column] = -1.0, 1.0
    return HandMachine(rows, {0: v0, 1: v1}, n_outputs=len(mp.LABELS), n_inputs=n_inputs)


def test_actions_differing_only_in_angle_rank_apart_when_their_cells_differ(smoke):
    config, out, _ = smoke
    ds = mp.load_dataset(out / "dataset.npz")
    config = dataclasses.replace(config, events=EventsConfig(state=("motor.angle", "flap.z")))
    n_inputs = int(ds.n_input_symbols)

    def u(machine, angle):
        res = grid_uncertainty(machine, config, ds)
        return res.uncertainty[(res.position == 4) & (res.speed == 2) & (res.angle == angle)][0]

    by_angle = _angle_machine(n_inputs, column=0)  # dataset's angles have mean 90°
    assert u(by_angle, 70) > u(by_angle, 110) == 0.0
    by_pose = _angle_machine(n_inputs, column=1)  # the resting pose: the same cell for both
    assert u(by_pose, 70) == u(by_pose, 110)
    res = grid_uncertainty(by_angle, config, ds)
    for speed in range(3):  # more than one value per speed: the angle's cell, not the speed
        assert len(np.unique(np.round(res.uncertainty[res.speed == speed], 9))) > 1


def test_the_picture_says_which_action_parts_the_machine_cannot_tell_apart(smoke):
    config, _, _ = smoke  # the input symbol is the time step only

    def note(*state):
        return _symbol_note(dataclasses.replace(config, events=EventsConfig(state=state)))

    assert note("flap.z", "finger.x", "motor.angle") == ""
    assert "start position" not in note("flap.z", "motor.start_y") and "angle" in note("flap.z")
    assert "start position, angle in neither" in note("flap.z", "finger.vx")


def test_a_ranking_written_elsewhere_runs_beside_the_runs_lock_holder(smoke, tmp_path):
    from experiments.rank import rank_run
    from experiments.rundir import RunDir, RunDirLocked

    _, out, _ = smoke
    with RunDir(out).locked():  # another process running (resuming, ranking) in the run dir
        res = rank_run(out, png=tmp_path / "ranking" / "u.png")
        assert res.csv.is_file() and res.png.is_file() and res.csv.parent == tmp_path / "ranking"
        with pytest.raises(RunDirLocked):
            rank_run(out)  # into the run directory: waits for the lock's holder


def test_the_ranking_reads_the_outcome_as_the_run_evaluates_it(smoke):
    config, out, _ = smoke
    ds = mp.load_dataset(out / "dataset.npz")
    machine = cx.Machine.from_json((out / "machine.json").read_text())
    label_set = dataclasses.replace(
        config, evaluation=dataclasses.replace(config.evaluation, outcome="label_set")
    )
    final, shown = grid_uncertainty(machine, config, ds), grid_uncertainty(machine, label_set, ds)
    assert np.all(np.isfinite(shown.uncertainty)) and np.all(shown.uncertainty >= 0)
    # the outputs' part and the masses are the machine's own under either readout
    np.testing.assert_array_equal(shown.observed_steps, final.observed_steps)
    assert shown.uncertainty.shape == final.uncertainty.shape
    # the outcome's part is the readout's: the two rank some actions differently
    assert np.any(np.abs(shown.uncertainty - final.uncertainty) > 1e-6)


def test_the_printed_top_says_how_many_actions_it_ties_with(smoke, tmp_path, capsys):
    """The smoke machine gives few distinct uncertainties: the top five tie with many other
    actions, and the terminal says so (their order among ties is only the action order)."""
    import csv
    from collections import Counter

    from experiments.cli import main as cli_main

    _, out, _ = smoke
    assert cli_main(["rank", str(out), "--out", str(tmp_path / "u.png")]) == 0
    printed = capsys.readouterr().out
    with open(tmp_path / "uncertainty_ranking.csv") as f:
        values = [round(float(r["uncertainty"]), 9) for r in csv.DictReader(f)]
    counts = Counter(values)
    assert len(counts) < len(values)  # the smoke run's ties
    lines = [ln for ln in printed.splitlines() if ln.startswith("  #")]
    assert len(lines) == 5
    for line, value in zip(lines, values, strict=False):
        others = counts[value] - 1
        assert (f"(tied with {others:,} other actions at this value)" in line) == (others > 0)
    assert f"  {len(counts):,} distinct values among {len(values):,} actions" in printed
    # and why: the smoke state holds the polyflap's pose only, the symbol the time step
    assert "start position, angle in neither the input symbol nor the start state" in printed


def test_actions_the_run_could_not_push_are_ranked_last_with_the_reason(smoke, tmp_path, capsys):
    """An action the run's simulation excluded (here: two the smoke run never drew, marked as
    jammed against the arm's base) is no candidate to try: after every other action, with why."""
    import csv
    import shutil

    from experiments.cli import main as cli_main

    _, out, _ = smoke
    run = tmp_path / "run"
    shutil.copytree(out, run)
    ds = mp.load_dataset(run / "dataset.npz")
    drawn = {tuple(int(v) for v in a) for a in ds.actions}
    grid = mp.select_actions(mp.ActionConfig(mode="grid"))
    jammed = [tuple(int(v) for v in a) for a in grid if tuple(int(v) for v in a) not in drawn][:2]
    ds = dataclasses.replace(
        ds, excluded_actions=np.array(jammed, np.int64), excluded_reasons=("arm base",) * 2
    )
    ds.save(run / "dataset.npz")
    assert cli_main(["rank", str(run), "--out", str(tmp_path / "r" / "u.png")]) == 0
    assert "ranked last, as the run could not push them: 2 jammed against the arm's base" in (
        capsys.readouterr().out
    )
    with open(tmp_path / "r" / "uncertainty_ranking.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(grid)
    last = {(int(r["position"]), int(r["speed"]), int(r["angle"])) for r in rows[-2:]}
    assert last == set(jammed) and {r["excluded"] for r in rows[-2:]} == {"arm base"}
    assert not any(r["excluded"] for r in rows[:-2])
    # the rest keep the machine's order: most uncertain first
    u = [float(r["uncertainty"]) for r in rows[:-2]]
    assert all(a >= b - 1e-9 for a, b in itertools.pairwise(u))
