"""Experiment configuration: TOML files -> frozen, typed, validated dataclasses.

The one loader of the project (:func:`typed_config.from_table`, stdlib only, also what
``mjx_polyflap.ScenarioConfig.from_dict`` uses) walks the fields of any dataclass, converts TOML lists
to tuples, checks every value against the field's annotated type, recurses into nested
dataclasses, and turns every problem into a :class:`ConfigError` that names the file, the dotted
key and what is allowed. Range checks live in the dataclasses' own ``__post_init__`` (the
libraries' configs raise ``ValueError`` naming the field); the loader re-raises them with the
file and section. This module adds the experiments' own configs, files, ``extends`` and
``--set`` overrides.

A config file maps its tables to the dataclasses::

    extends = "paper.toml"         # optional: start from another file (see load_table)
    name = "paper"                 # top level: ExperimentConfig's own scalars
    description = "one line, shown by --list"
    seed = 0
    [scene] [actions] [push] [labels] [encoding] [simulation]   -> mjx_polyflap.*Config
    [extract]                                                     -> cryssmex_jax.ExtractConfig
    [events] [evaluation] [report] [active] [compare]             -> this module
    [sweep]                                                       -> experiments.sweep (sweep files only)

``--set section.key=value`` overrides parse ``value`` as a TOML value
(``--set actions.n=20``, ``--set encoding.angle='"bin"'``; a bare word such as
``--set encoding.angle=bin`` is taken as a string).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import re
import tomllib
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import cryssmex_jax as cx
import mjx_polyflap as mp
from typed_config import ConfigError, describe, from_table, to_plain

__all__ = [
    "SPLIT_KINDS",
    "ActiveConfig",
    "CompareConfig",
    "ConfigError",
    "EvaluationConfig",
    "EventsConfig",
    "ExperimentConfig",
    "RecurrentConfig",
    "ReportConfig",
    "apply_overrides",
    "canonical_json",
    "check_runnable",
    "config_diff",
    "config_from_dict",
    "config_hash",
    "config_to_dict",
    "defaults_of",
    "from_table",
    "load_config",
    "load_table",
    "parse_override",
    "run_description",
    "with_defaults",
]

POSE_COMPONENTS = ("x", "y", "z", "roll", "pitch", "yaw")
Strategy = Literal["information_gain", "uncertainty", "random", "stratified", "farthest"]


# --------------------------------------------------------------------------- experiments' own configs


# The polyflap's 6-D pose: the seed paper's state (Sec. 3).
FLAP_POSE = ("flap.x", "flap.y", "flap.z", "flap.roll", "flap.pitch", "flap.yaw")
# Bare pose names of configs written before the named components ("x" = "flap.x").
_LEGACY_POSE = dict(zip(POSE_COMPONENTS, FLAP_POSE, strict=True))
Normalize = Literal["zscore", "none"]
Indicators = Literal["unit", "zscore"]


def state_component_names() -> tuple[str, ...]:
    """Every name ``[events] state`` accepts: the dataset's components (``mp.COMPONENTS``:
    flap pose / tilt / velocity, finger pose / velocity, joints, motor features), sorted."""
    return tuple(sorted(mp.COMPONENTS))


@dataclasses.dataclass(frozen=True)
class EventsConfig:
    """How a recorded push becomes a CrySSMEx event sequence (seed paper, Sec. 3; docs/cryssmex.md §1).

    state:     named components of the state vector s_t, in this order (``mp.COMPONENTS``):
               "flap.x|y|z|roll|pitch|yaw" (polyflap pose, m / rad), "flap.tilt" (rad about the
               fold line), "flap.vx|vy|vz|wx|wy|wz" (polyflap velocity from the simulation's
               free-joint qvel, m/s / rad/s), "finger.x|y|z|roll|pitch|yaw" (finger pose),
               "finger.vx|vy|vz", "joint.J1".."J5", and "motor.start_x|start_y|start_z|speed|
               angle" (the push's motor command, one value per push, repeated on every frame),
               "output.tilts_back|tilts_over|no_movement|moves_backwards|moves_forwards" (0/1
               indicators of the previous output y_t at frame t, frame 0 = "no movement": what
               persistence and the Markov baseline read), "push.time" (s since the push began:
               the time step as a state feature) and "rel.*" (the finger and the polyflap in the
               polyflap's own frame; list, units and frames in ``mjx_polyflap._dataset``).
               The bare pose names "x" .. "yaw" mean "flap.x" .. "flap.yaw".
    normalize: "zscore" (default; the paper normalises every feature to mean 0, sd 1): the mean
               and sd of each component over the TRAINING pushes' frames, stored with the machine
               (cx.Normalizer) so held-out pushes, predictions and the uncertainty ranking go
               through the same transform; a component with sd 0 keeps scale 1. "none": raw units.
    scale:     per-component multiplier applied after normalising (one per entry of `state`);
               CrySSMEx quantizes by Euclidean distance, so this weighs a component. Empty = 1.0.
    indicators: how the previous-output indicators "output.<label>" (0/1 one-hot of y_t) are
               scaled under normalize = "zscore": "unit" (default) keeps them 0/1 (times their
               `scale` entry), so any change of label moves the vector by sqrt(2) sd-units;
               "zscore" z-scores them like every component, which blows a rare label up.
               Ignored under normalize = "none". Why "unit": docs/design/state-weights.md.
    """

    state: tuple[str, ...] = FLAP_POSE
    normalize: Normalize = "zscore"
    scale: tuple[float, ...] = ()
    indicators: Indicators = "unit"

    def __post_init__(self) -> None:
        allowed = state_component_names()
        if not self.state:
            raise ValueError(f"state: must name at least one component; allowed: {allowed}")
        for c in self.state:
            if c not in allowed and c not in _LEGACY_POSE:
                raise ValueError(f"state: unknown component {c!r}; allowed: {allowed}")
        if len(set(self.components)) != len(self.components):
            raise ValueError(f"state: components must be distinct, got {self.state}")
        if self.normalize not in typing.get_args(Normalize):
            raise ValueError(
                f"normalize: {self.normalize!r}; allowed: {typing.get_args(Normalize)}"
            )
        if self.scale and len(self.scale) != len(self.state):
            raise ValueError(
                f"scale: needs one entry per state component ({len(self.state)}), got {len(self.scale)}"
            )
        for s in self.scale:
            if not (math.isfinite(s) and s > 0):
                raise ValueError(f"scale: entries must be finite and > 0, got {s}")
        if self.indicators not in typing.get_args(Indicators):
            raise ValueError(
                f"indicators: {self.indicators!r}; allowed: {typing.get_args(Indicators)}"
            )

    @property
    def components(self) -> tuple[str, ...]:
        """The state's component names in canonical form ("x" -> "flap.x")."""
        return tuple(_LEGACY_POSE.get(c, c) for c in self.state)

    @property
    def scales(self) -> tuple[float, ...]:
        return self.scale if self.scale else (1.0,) * len(self.state)


# The kinds of outer split (experiments.evaluate.splits).
SPLIT_KINDS = ("pushes", "start_positions", "angle_bands", "speeds")


@dataclasses.dataclass(frozen=True)
class EvaluationConfig:
    """How the machine is evaluated (``experiments.evaluate``; docs/cryssmex.md §5). The reasons
    for the defaults (folds, back-off, smoothing, the inner split) and their measurements are in
    docs/design/backoff-and-smoothing.md.

    split:          the outer split(s) of the evaluation, one kind or a list of kinds
                    (``experiments.evaluate.splits``): "pushes" (the default: a random k-fold
                    over pushes), "start_positions", "angle_bands", "speeds" (held-out
                    actions); each kind is its own results table, the inner split of every
                    fold is drawn the same way.
    lookups:        also score the lookup baselines that memorise the training pushes (nearest
                    push in action parameters, nearest training state at the same step, the
                    (speed, start, angle bucket, step) table; ``experiments.evaluate.lookups``).
    folds:          k of the k-fold cross-validation over pushes (every push held out once; each
                    fold extracts its own machine), in [2, 20], or 0 = no held-out evaluation
                    (only the fit on the training pushes). Default 5.
    seed:           seed of the fold partition (and of the active loop's split; numpy default_rng).
    horizons:       forecast horizons h in steps (each >= 1, increasing); "to the end of the push"
                    is always added.
    filter_outputs: the filtered mode conditions the belief on every observed output as well as
                    on the observed pose.
    held_out_fraction: the active-learning loop's held-out share of its pool, in [0, 0.9]
                    (``[active]`` configs only; experiments use ``folds``).
    backoff:        what a state-based method (the machine, the label machines of the
                    baselines, IOAlergia) predicts at a (state, symbol) pair it never saw
                    (``evaluate.state_backoff``): "none" = no mass (then the shared per-symbol
                    fallback), "state" = its own p(y, q' | q) over all inputs, "product" = that
                    times p(y | x) / p(y) of the training pushes (the naive-Bayes combination of
                    the two shorter contexts). Default "product".
    smoothing:      also score every method's log-likelihood smoothed by the back-off mixture
                    (1 − λ) p + λ p_fallback, λ chosen per method and mode on an inner split of
                    each fold's training pushes (``experiments.evaluate``; costs one more
                    extraction per fold, on the inner split's fit part).
    selection_fraction: share of each fold's training pushes in that inner split's selection
                    part, in (0, 0.5]. 0.25, as ``[compare] selection_fraction``: with equal
                    values and the same ``seed`` every method's λ and IOAlergia's eps come from
                    the same pushes.
    outcome:        how the machine reads a push's outcome off its open loop from the first
                    state (``evaluate.outcome``): "final_state" = its belief over the final
                    state through p(o | q_T) of the training pushes (the paper's reading, the
                    default); "label_set" = its belief over (final state, the labels shown so
                    far) through p(o | q_T, labels shown). Pushes that tilted and fell back,
                    slid, or never moved can end at rest in one cell: the labels shown keep the
                    push's course, but each (final state, label set) needs training pushes of
                    its own. On the paper config's inner splits (54 fit pushes: 22 rows, half of
                    one push) "label_set" loses (0.67 against 0.74, 3 folds); on the full
                    grid's held-out start positions it wins (0.80 / 0.84 against 0.67 / 0.69),
                    and configs/full_grid_frame.toml uses it (docs/design/state-weights.md).
                    IOAlergia's outcome, ``rank`` and the active loop's outcome uncertainty are
                    read the same way; the recurrent peers take the outcome of the training push
                    whose forecast is nearest theirs, under either value.

    The log-likelihood's probability floor is one constant, ``experiments.evaluate.PROB_FLOOR``.
    """

    folds: int = 5
    seed: int = 0
    horizons: tuple[int, ...] = (1, 5, 10)
    filter_outputs: bool = True
    held_out_fraction: float = 0.2
    backoff: Literal["none", "state", "product"] = "product"
    smoothing: bool = True
    selection_fraction: float = 0.25
    split: str | tuple[str, ...] = "pushes"
    lookups: bool = True
    outcome: Literal["final_state", "label_set"] = "final_state"

    def __post_init__(self) -> None:
        kinds = self.split_kinds
        bad = [k for k in kinds if k not in SPLIT_KINDS] or (
            ["(none)"] if not kinds else [k for k in kinds if kinds.count(k) > 1][:1]
        )
        if bad:
            raise ValueError(
                f"split: {bad[0]!r} is not a kind or is repeated; allowed: {list(SPLIT_KINDS)}"
            )
        if not (self.folds == 0 or 2 <= self.folds <= 20):
            raise ValueError(f"folds: must be 0 or in [2, 20], got {self.folds}")
        if not (0.0 < self.selection_fraction <= 0.5):
            raise ValueError(
                f"selection_fraction: must be in (0, 0.5], got {self.selection_fraction}"
            )
        if not (0.0 <= self.held_out_fraction <= 0.9):
            raise ValueError(
                f"held_out_fraction: must be in [0, 0.9], got {self.held_out_fraction}"
            )
        if self.seed < 0:
            raise ValueError(f"seed: must be >= 0, got {self.seed}")
        h = tuple(self.horizons)
        if not h or any(v < 1 for v in h) or any(b <= a for a, b in itertools.pairwise(h)):
            raise ValueError(f"horizons: must be increasing integers >= 1, got {list(h)}")
        object.__setattr__(self, "horizons", h)

    @property
    def split_kinds(self) -> tuple[str, ...]:
        """``split`` as a tuple of kinds."""
        return (self.split,) if isinstance(self.split, str) else tuple(self.split)


@dataclasses.dataclass(frozen=True)
class ReportConfig:
    """What the report stage draws.

    render_frame:  render a scene frame with mjx_polyflap.render_frame (needs an OpenGL context).
    animation:     also render that push as a GIF (push.gif, one frame per record, real time);
                   only with render_frame.
    frame_push:    index (into the dataset) of the push whose frame is rendered (clipped to
                   the dataset size); -1 = the push that tilts the polyflap furthest (|θ|), so
                   the picture shows a push doing something (push 0 of the paper grid never
                   touches the flap).
    frame_index:   frame of that push to render; -1 = the frame of its largest |θ|, or its last
                   frame when |θ| stays below ``[labels] tilted`` (the outcome's threshold).
    max_drawn_states: the automaton picture (machine.png / .svg / .dot) shows at most this many
                   states, the most visited (the resting state always), and says how many are
                   left out, in [1, 200]. 40: every state of the paper config's machines
                   (32-38 states) is drawn, the rarely visited tilted ones included.
    gallery_states: thumbnails of the most visited states rendered at the mean pose of their frames
                   (gallery.png, gallery/q<k>.png; needs an OpenGL context, so only with
                   render_frame), in [0, 200]; 0 = no gallery. 16: four rows of four, which
                   on the paper run's 32-state machine show the states of 69 % of its frames
                   (and its one "leaning over" state).
    forecasts:     draw the best / median / worst held-out push (forecast_<rank>.png; needs
                   ``[evaluation] folds`` >= 2).
    layout:        "auto": in the automaton's columns (time of first entry) Graphviz ``dot``
                   orders the states when it is on PATH, else the project's layout does (by
                   tilt); "dynamics": always the project's.
    dpi:           resolution of the PNG figures, in [50, 400] dots per inch.
    note:          Markdown added to the report's "Input encoding" section (e.g. the reasoning
                   behind the config's encoding, with the sweep's measured figures).
    automaton:     how machine.dot / .png / .svg read the machine: "mealy" (edges "y: inputs")
                   or "moore" (the outputs on entry on the states, boxes of input symbols on the
                   edges; the seed paper's Fig. 2), for any run.
    """

    render_frame: bool = True
    animation: bool = True
    frame_push: int = -1
    frame_index: int = -1
    max_drawn_states: int = 40
    dpi: int = 110
    note: str = ""
    automaton: Literal["mealy", "moore"] = "mealy"
    gallery_states: int = 16
    forecasts: bool = True
    layout: Literal["auto", "dynamics"] = "auto"

    def __post_init__(self) -> None:
        if self.frame_push < -1:
            raise ValueError(f"frame_push: must be >= -1, got {self.frame_push}")
        if self.frame_index < -1:
            raise ValueError(f"frame_index: must be >= -1, got {self.frame_index}")
        if not (1 <= self.max_drawn_states <= 200):
            raise ValueError(f"max_drawn_states: must be in [1, 200], got {self.max_drawn_states}")
        if not (50 <= self.dpi <= 400):
            raise ValueError(f"dpi: must be in [50, 400], got {self.dpi}")
        if not (0 <= self.gallery_states <= 200):
            raise ValueError(f"gallery_states: must be in [0, 200], got {self.gallery_states}")
        for name, allowed in (("automaton", ("mealy", "moore")), ("layout", ("auto", "dynamics"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}: {getattr(self, name)!r}; allowed: {allowed}")


@dataclasses.dataclass(frozen=True)
class ActiveConfig:
    """Active learning (run by experiments.active.run_active; rules in experiments.active).

    initial_pushes: pushes drawn (seeded) before the first extraction, >= 1; the same for every
                    strategy of a seed.
    batch_size:     pushes added per round, >= 1.
    rounds:         number of acquisition rounds, >= 1.
    strategies:     selection strategies compared, from ("information_gain", "uncertainty",
                    "random", "stratified", "farthest"): the expected information gain of the
                    committee's Dirichlet posteriors, greedy over the batch
                    (experiments.active.acquire), the machine's action uncertainty, a uniform
                    draw, a uniform draw among the least represented (start position, speed)
                    cells (the control every strategy is tested against), and the farthest
                    point in the action space (z-scored motor features).
    seeds:          one run per seed and strategy, each >= 0; a seed fixes the held-out and the
                    initial pushes of every strategy.
    horizon:        forecast horizon h (steps, >= 1) of the learning curves' forecast metrics;
                    it must be one of ``[evaluation] horizons`` (the scorer's rows).
    balance_speeds: every strategy draws the initial pushes and each batch as equal shares of
                    every speed of the pool (initial_pushes and batch_size multiples of the number
                    of speeds), the strategy choosing within each speed, so every strategy and
                    seed has the same recorded steps at a budget (a fair cost). False: free
                    choice of speed.
    split:          how each seed's held-out pushes are drawn: "pushes" (a seeded share of the
                    pushes) or "start_positions" (every push of a seeded share of the start
                    positions: unseen starts); the share is ``[evaluation] held_out_fraction``.
    committee:      machines the information gain is averaged over, >= 1: the round's machine
                    with its transition counts taken on bootstrap resamples of the training
                    pushes (the first: the training pushes themselves).
    score_pushes:   the held-out pushes each round is scored on: a seeded sample of this many of
                    the seed's held-out pushes (the same for every strategy; all of them are kept
                    out of the candidates), or 0 = all of them. The scorer's cost grows with the
                    held-out steps (every forecast row), which dominate a round on a large pool.
    prior_strength: α0 > 0, the pseudo-count of the Dirichlet prior of each (state, symbol) pair
                    (its shape: the back-off distribution of the pair) and of each final state's
                    outcome (its shape: the training outcome distribution).
    """

    initial_pushes: int = 6
    batch_size: int = 6
    rounds: int = 5
    strategies: tuple[Strategy, ...] = ("information_gain", "uncertainty", "random", "stratified")
    seeds: tuple[int, ...] = tuple(range(10))
    horizon: int = 10
    balance_speeds: bool = True
    split: Literal["pushes", "start_positions"] = "pushes"
    committee: int = 3
    score_pushes: int = 0
    prior_strength: float = 1.0

    def __post_init__(self) -> None:
        for name in ("initial_pushes", "batch_size", "rounds", "horizon", "committee"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: must be >= 1, got {getattr(self, name)}")
        allowed = typing.get_args(Strategy)
        if not self.strategies:
            raise ValueError(f"strategies: must name at least one of {allowed}")
        for s in self.strategies:
            if s not in allowed:
                raise ValueError(f"strategies: unknown strategy {s!r}; allowed: {allowed}")
        if len(set(self.strategies)) != len(self.strategies):
            raise ValueError(f"strategies: must be distinct, got {self.strategies}")
        if not self.seeds:
            raise ValueError("seeds: must hold at least one seed")
        for s in self.seeds:
            if s < 0:
                raise ValueError(f"seeds: must be >= 0, got {s}")
        if len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds: must be distinct, got {self.seeds}")
        if self.score_pushes < 0:
            raise ValueError(f"score_pushes: must be >= 0 (0 = all), got {self.score_pushes}")
        if self.split not in ("pushes", "start_positions"):
            raise ValueError(
                f"split: unknown {self.split!r}; allowed: ('pushes', 'start_positions')"
            )
        if not (math.isfinite(self.prior_strength) and self.prior_strength > 0):
            raise ValueError(
                f"prior_strength: must be a finite number > 0, got {self.prior_strength}"
            )


def _check_net_int(name: str, v: Any, lo: int, hi: int) -> None:
    if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
        raise ValueError(f"RecurrentConfig.{name}={v!r}; must be an int in [{lo}, {hi}]")


def _check_net_float(name: str, v: Any, lo: float, hi: float, *, open_lo: bool = True) -> None:
    ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
    ok = ok and (lo < v if open_lo else lo <= v) and v <= hi
    if not ok:
        bracket = "(" if open_lo else "["
        raise ValueError(f"RecurrentConfig.{name}={v!r}; must be a number in {bracket}{lo}, {hi}]")


@dataclasses.dataclass(frozen=True)
class RecurrentConfig:
    """Network size and training of the recurrent peer (validated on construction).

    The defaults' measurements (``benchmarks/bench_recurrent.py``) are in docs/design/peers.md.
    """

    cell: Literal["lstm", "gru"] = "lstm"  # flax nnx.OptimizedLSTMCell / nnx.GRUCell
    hidden: int = 64  # cell width (units)
    learning_rate: float = 3e-3  # adam step size
    max_grad_norm: float = 1.0  # global-norm gradient clipping (the usual guard for BPTT)
    batch_size: int = 32  # pushes per optimiser step (the last batch is padded, padding weighs 0)
    max_epochs: int = 300  # upper bound on passes over the training pushes
    patience: int = 20  # epochs without a lower validation loss before stopping (not tuned)
    validation_fraction: float = 0.2  # share of the training pushes held out for early stopping
    # Probability that a push in a batch is fully observed (cut t0 = T_i) instead of cut at a
    # uniform t0.
    teacher_forcing: float = 0.0
    seed: int = 0  # validation split, initial parameters, batch order, observation cuts

    def __post_init__(self):
        if self.cell not in ("lstm", "gru"):
            raise ValueError(f"RecurrentConfig.cell={self.cell!r}; allowed 'lstm', 'gru'")
        _check_net_int("hidden", self.hidden, 1, 4096)
        _check_net_float("learning_rate", self.learning_rate, 0.0, 1.0)
        _check_net_float("max_grad_norm", self.max_grad_norm, 0.0, 1e6)
        _check_net_int("batch_size", self.batch_size, 1, 1_000_000)
        _check_net_int("max_epochs", self.max_epochs, 1, 1_000_000)
        _check_net_int("patience", self.patience, 1, 1_000_000)
        _check_net_float("validation_fraction", self.validation_fraction, 0.0, 0.9)
        _check_net_float("teacher_forcing", self.teacher_forcing, 0.0, 1.0, open_lo=False)
        _check_net_int("seed", self.seed, 0, 2**31 - 1)


# IOAlergia's encodings (experiments.peers.ENCODINGS): the input symbol it learns from.
PeerEncoding = Literal["run", "speed", "constant"]
# The recurrent peers' cells (RecurrentConfig.cell; experiments.peers.PEERS keys).
RecurrentCell = Literal["lstm", "gru"]


@dataclasses.dataclass(frozen=True)
class CompareConfig:
    """The peers on the same folds (experiments.peers): AALpy's IOAlergia and a
    recurrent network, scored in the evaluation's modes beside CrySSMEx.

    aalpy:      learn passive IOAlergia on each fold's training pushes (symbols only, no poses).
    eps:        IOAlergia's Hoeffding significances to sweep, each in (0, 2] (one number is a
                sweep of one, kept as given; ``eps_values`` is always the tuple). Default: the
                whole range, 0.005 to 2. Larger eps = a stricter compatibility test = fewer
                merges; why the whole range: docs/design/peers.md.
    encodings:  input symbols IOAlergia learns from, from "run" (the run's own [encoding]
                symbol), "speed" (the push's speed only: 3 symbols) and "constant" (one symbol).
                With the time step in the run's symbol, inputs at different depths of the prefix
                tree never meet, so IOAlergia merges everything into one state (the per-symbol
                table); the others let it learn from recurring symbols.
    selection_fraction: share of each fold's training pushes held out (seeded by
                [evaluation] seed) to pick the best (encoding, eps) per mode; the chosen setting
                is then learned on all the fold's training pushes. The test pushes never choose.
    max_traces: IOAlergia learns from at most this many of the training pushes (a subsample
                seeded by [evaluation] seed; none = all). AALpy's prefix tree and merges are pure
                Python and their cost grows faster than the pushes with the many states the
                "constant" and "speed" encodings keep (docs/design/peers.md).
    recurrent:  the recurrent peer(s) (experiments.peers.recurrent) per fold: false (none, the
                default: a network fit per fold costs), true (the [compare.network] cell, an LSTM
                unless it says "gru"), a cell ("lstm" / "gru") or a list of cells (both, one row
                set each). The cell named here overrides [compare.network] cell.
    network:    the recurrent peer's size and training ([compare.network], RecurrentConfig).

    A peer whose optional extra is missing (AALpy for IOAlergia, flax for the networks) fails
    here, on loading the config, before any fold work (a ConfigError naming the extra and its
    install command).
    """

    aalpy: bool = True
    eps: tuple[float, ...] | float = (0.005, 0.05, 0.5, 1.0, 1.5, 2.0)
    encodings: tuple[PeerEncoding, ...] = ("run", "speed", "constant")
    selection_fraction: float = 0.25
    max_traces: int | None = None
    recurrent: bool | RecurrentCell | tuple[RecurrentCell, ...] = False
    network: RecurrentConfig = dataclasses.field(default_factory=RecurrentConfig)

    def __post_init__(self) -> None:
        eps = self.eps_values
        if not eps:
            raise ValueError("eps: must hold at least one value in (0, 2]")
        for e in eps:
            if isinstance(e, bool) or not isinstance(e, int | float) or not (0.0 < e <= 2.0):
                raise ValueError(f"eps: must be in (0, 2], got {e}")
        if len(set(eps)) != len(eps):
            raise ValueError(f"eps: values must be distinct, got {list(eps)}")
        if not isinstance(self.eps, int | float):
            object.__setattr__(self, "eps", tuple(self.eps))
        allowed = typing.get_args(PeerEncoding)
        if not self.encodings:
            raise ValueError(f"encodings: must name at least one of {allowed}")
        for e in self.encodings:
            if e not in allowed:
                raise ValueError(f"encodings: unknown encoding {e!r}; allowed: {allowed}")
        if len(set(self.encodings)) != len(self.encodings):
            raise ValueError(f"encodings: must be distinct, got {list(self.encodings)}")
        object.__setattr__(self, "encodings", tuple(self.encodings))
        if not (0.0 < self.selection_fraction <= 0.5):
            raise ValueError(
                f"selection_fraction: must be in (0, 0.5], got {self.selection_fraction}"
            )
        if not isinstance(self.network, RecurrentConfig):
            raise ValueError(f"network: expected a [compare.network] table, got {self.network!r}")
        if self.max_traces is not None and (
            isinstance(self.max_traces, bool)
            or not isinstance(self.max_traces, int)
            or self.max_traces < 2
        ):
            raise ValueError(f"max_traces: must be an int >= 2 or absent, got {self.max_traces!r}")
        if isinstance(self.recurrent, list | tuple):
            object.__setattr__(self, "recurrent", tuple(self.recurrent))
        cells = typing.get_args(RecurrentCell)
        for c in self.cells:
            if c not in cells:
                raise ValueError(f"recurrent: unknown cell {c!r}; allowed: true, false, {cells}")
        if len(set(self.cells)) != len(self.cells):
            raise ValueError(f"recurrent: cells must be distinct, got {list(self.cells)}")
        from experiments.peers.registry import PEERS  # import-light: no AALpy, no flax

        missing = PEERS.missing_extra(self.peer_keys)
        if missing is not None:
            raise ConfigError(missing)

    @property
    def eps_values(self) -> tuple[float, ...]:
        """The eps sweep as a tuple (a single number is a sweep of one)."""
        return (self.eps,) if isinstance(self.eps, int | float) else tuple(self.eps)

    @property
    def cells(self) -> tuple[str, ...]:
        """The recurrent peers' cells (``recurrent``: false = none, true = the network's)."""
        r = self.recurrent
        if isinstance(r, bool):
            return (self.network.cell,) if r else ()
        return (r,) if isinstance(r, str) else tuple(r)

    @property
    def peer_keys(self) -> tuple[str, ...]:
        """The peers asked for, as ``experiments.peers.PEERS`` keys: IOAlergia, then the cells."""
        return (("ioalergia",) if self.aalpy else ()) + self.cells


@dataclasses.dataclass(frozen=True)
class ExperimentConfig:
    """A whole experiment: simulation (mjx_polyflap), extraction (cryssmex_jax), evaluation, report.

    name:        run name, used for the default run directory runs/<name>-<timestamp>;
                 letters, digits, '-', '_', '.'.
    description: one line, shown by `python -m experiments --list`.
    seed:        master seed of the experiment, recorded in the summary and passed to the
                 active-learning driver; the split and the action sample have their own seeds
                 ([evaluation].seed, [actions].seed) so each part can be varied alone.
    events:      how pushes become CrySSMEx events (experiments' own; not in mp.ScenarioConfig).
    active / compare: optional; absent table = None.
    """

    name: str = "experiment"
    description: str = ""
    seed: int = 0
    scene: mp.SceneConfig = dataclasses.field(default_factory=mp.SceneConfig)
    actions: mp.ActionConfig = dataclasses.field(default_factory=mp.ActionConfig)
    push: mp.PushConfig = dataclasses.field(default_factory=mp.PushConfig)
    labels: mp.LabelConfig = dataclasses.field(default_factory=mp.LabelConfig)
    encoding: mp.EncodingConfig = dataclasses.field(default_factory=mp.EncodingConfig)
    simulation: mp.SimConfig = dataclasses.field(default_factory=mp.SimConfig)
    extract: cx.ExtractConfig = dataclasses.field(default_factory=cx.ExtractConfig)
    evaluation: EvaluationConfig = dataclasses.field(default_factory=EvaluationConfig)
    report: ReportConfig = dataclasses.field(default_factory=ReportConfig)
    active: ActiveConfig | None = None
    compare: CompareConfig | None = None
    events: EventsConfig = dataclasses.field(default_factory=EventsConfig)

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[A-Za-z0-9_.\-]{1,80}", self.name):
            raise ValueError(
                f"name: must be 1..80 characters from letters, digits, '-', '_', '.', got {self.name!r}"
            )
        if "\n" in self.description:
            raise ValueError("description: must be one line")
        if self.seed < 0:
            raise ValueError(f"seed: must be >= 0, got {self.seed}")
        self.sim_config()  # cross-section checks of mp.ScenarioConfig (e.g. sample_period vs timestep)

    def sim_config(self) -> mp.ScenarioConfig:
        """The mjx_polyflap part of this experiment as one mp.ScenarioConfig."""
        return mp.ScenarioConfig(
            scene=self.scene,
            actions=self.actions,
            push=self.push,
            labels=self.labels,
            encoding=self.encoding,
            simulation=self.simulation,
        )


# --------------------------------------------------------------------------- files and overrides


# The configs shipped with the project (``python -m experiments --list``).
SHIPPED_CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def load_table(path: str | Path) -> dict[str, Any]:
    """Read a TOML file with its ``extends`` chain resolved; errors are ConfigErrors naming the file.

    ``extends = "paper.toml"`` (a path relative to the file, else the shipped config of that
    name, so a config of one's own anywhere can start from one) starts from that file's table and
    merges this file's keys over it: a table merges key by key (recursively), any other value
    replaces the inherited one. The result holds no ``extends`` key.
    """
    return _load_table(Path(path), ())


def _load_table(path: Path, chain: tuple[Path, ...]) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"{path}: cannot read config file: {e.strerror or e}") from e
    except UnicodeDecodeError as e:
        raise ConfigError(
            f"{path}: not a text file (byte {e.start} is not UTF-8); a config is a TOML file "
            "such as configs/smoke.toml"
        ) from e
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from e
    if not table:
        raise ConfigError(
            f"{path}: empty config file (no keys); start from a shipped config "
            '(python -m experiments --list), e.g. extends = "smoke.toml"'
        )
    parent = table.pop("extends", None)
    if parent is None:
        return table
    if not isinstance(parent, str):
        raise ConfigError(f"{path}: extends: expected a file name (string), got {describe(parent)}")
    base_path = (path.parent / parent).resolve()
    shipped = SHIPPED_CONFIGS / parent
    if not base_path.exists() and Path(parent).name == parent and shipped.is_file():
        base_path = shipped.resolve()  # a shipped config's name, from a file anywhere
    if not base_path.is_file():
        raise ConfigError(
            f"{path}: extends = {parent!r}: no file {base_path} (a path relative to {path.name}, "
            "or a shipped config's name: python -m experiments --list)"
        )
    if base_path in chain or base_path == path.resolve():
        raise ConfigError(f"{path}: extends {parent!r} makes a cycle")
    base = _load_table(base_path, (*chain, path.resolve()))
    return _merge(base, table)


def _merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


_BARE_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_\-]*")


def parse_override(text: str) -> tuple[tuple[str, ...], Any]:
    """Parse one `--set section.key=value` into (dotted key path, TOML value)."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected section.key=value (missing '=')")
    dotted, raw = text.split("=", 1)
    dotted = dotted.strip()
    parts = tuple(p.strip() for p in dotted.split("."))
    if not dotted or any(not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", p) for p in parts):
        raise ConfigError(f"--set {text!r}: bad key {dotted!r}; expected section.key=value")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError as e:
        if _BARE_WORD.fullmatch(raw) and raw not in ("true", "false", "inf", "nan"):
            value = raw  # a bare word: take it as a string
        else:
            raise ConfigError(
                f"--set {text!r}: value {raw!r} is not a TOML value ({e}); "
                "write strings as '\"text\"', lists as [1, 2]"
            ) from e
    return parts, value


def apply_overrides(table: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Return a copy of `table` with every `--set a.b=value` applied (value parsed as TOML)."""
    out = json.loads(json.dumps(table))  # deep copy of plain TOML data
    for text in overrides:
        parts, value = parse_override(text)
        node = out
        for i, p in enumerate(parts[:-1]):
            child = node.setdefault(p, {})
            if not isinstance(child, dict):
                raise ConfigError(
                    f"--set {text!r}: {'.'.join(parts[: i + 1])} is a value, not a table"
                )
            node = child
        node[parts[-1]] = value
    return out


def config_from_dict(table: Mapping[str, Any], where: str = "<config>") -> ExperimentConfig:
    """Build and validate an ExperimentConfig from a plain (TOML-shaped) dict."""
    table = dict(table)
    table.pop("sweep", None)
    config = from_table(ExperimentConfig, table, where)
    check_runnable(config, where)
    return config


def check_runnable(config: ExperimentConfig, where: str = "<config>") -> None:
    """What the sections' own checks cannot see, checked before anything is simulated: every
    push records at least one step (``push.sample_period`` within the shortest push), and a
    k-fold evaluation has at least ``folds`` actions to hold out. Raises ConfigError naming the
    key."""
    push = config.push
    shortest = min(push.durations) + push.settle
    if push.sample_period > shortest:
        raise ConfigError(
            f"{where}: push.sample_period: {push.sample_period} s is longer than the shortest "
            f"push ({shortest:g} s = min(durations) + settle), which would record no step; "
            "lower it"
        )
    folds = config.evaluation.folds
    if config.active is None and folds:
        from experiments.evaluate.engine import unit_shortfall  # it imports this module

        actions = mp.select_actions(config.actions)
        n = len(actions)
        if folds > n:
            raise ConfigError(
                f"{where}: evaluation.folds: {folds} folds need at least {folds} pushes, but "
                f"[actions] gives {n}; lower folds (2 <= folds <= pushes, or 0) or add actions"
            )
        short = unit_shortfall(config, actions)
        if short is not None:
            raise ConfigError(f"{where}: {short}; lower folds or add actions")


def load_config(path: str | Path, overrides: Sequence[str] = ()) -> ExperimentConfig:
    """Load `path` (TOML), apply `--set` overrides, validate -> ExperimentConfig.

    A sweep file (one with a [sweep] table) loads as its base config; use
    experiments.sweep.load_sweep for the combinations.
    """
    where = str(path)
    table = apply_overrides(load_table(path), overrides)
    if overrides:
        where += " (with --set " + " ".join(overrides) + ")"
    return config_from_dict(table, where)


# --------------------------------------------------------------------------- canonical form


def config_to_dict(config: Any) -> dict[str, Any]:
    """A config (any dataclass tree) as a plain JSON-able dict; tuples become lists, None stays."""
    return to_plain(config)


def canonical_json(config: Any) -> str:
    """Canonical JSON text of a config (sorted keys, fixed separators): for storing and diffing."""
    return json.dumps(config_to_dict(config), sort_keys=True, indent=1, allow_nan=False) + "\n"


def config_hash(config: Any) -> str:
    """sha256 of the canonical JSON of a config (or of one section of it)."""
    return hashlib.sha256(canonical_json(config).encode()).hexdigest()


def defaults_of(config: Any) -> dict[str, Any]:
    """The plain dict of ``config``'s shape with every value at its class's default: each
    dataclass section (an optional one too, where ``config`` has it) as its own type's default
    instance. A class that cannot be built from its defaults alone gives only its sections, and
    a plain mapping (a sweep's stored spec) only its dataclass values' defaults."""
    if isinstance(config, Mapping):
        return {
            k: defaults_of(v)
            for k, v in config.items()
            if dataclasses.is_dataclass(v) or isinstance(v, Mapping)
        }
    if not dataclasses.is_dataclass(config):
        return {}
    try:
        default = type(config)()
    except (TypeError, ValueError):  # required fields, or defaults that do not validate alone
        default = None
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            out[f.name] = defaults_of(value)
        elif default is not None:
            out[f.name] = to_plain(getattr(default, f.name))
    return out


def with_defaults(stored: Mapping[str, Any], defaults: Mapping[str, Any]) -> dict[str, Any]:
    """``stored`` (a plain config dict) with every key it lacks, at any depth, taken from
    ``defaults``: a config written before a field existed reads as that field at its default,
    which is what the field's default means for the code that wrote it."""
    out = dict(stored)
    for k, v in defaults.items():
        if k not in out:
            out[k] = v
        elif isinstance(out[k], Mapping) and isinstance(v, Mapping):
            out[k] = with_defaults(out[k], v)
    return out


_ABSENT = object()  # a key one config dict lacks (config_diff)


def config_diff(a: Mapping[str, Any], b: Mapping[str, Any], prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two plain config dicts (sorted). A key absent on
    one side equals ``None`` on the other, and a table absent on one side is compared with an
    empty one, so its keys are named (a table of options stores only those not at their
    defaults)."""
    keys = sorted(set(a) | set(b))
    out: list[str] = []
    for k in keys:
        dotted = f"{prefix}{k}"
        va, vb = a.get(k, _ABSENT), b.get(k, _ABSENT)
        if va is _ABSENT and isinstance(vb, Mapping):
            va = {}
        if vb is _ABSENT and isinstance(va, Mapping):
            vb = {}
        if isinstance(va, Mapping) and isinstance(vb, Mapping):
            out.extend(config_diff(va, vb, dotted + "."))
        elif (va is None and vb is _ABSENT) or (va is _ABSENT and vb is None):
            continue
        elif va != vb:
            out.append(dotted)
    return out


def _shipped_config_described(config: ExperimentConfig) -> tuple[Path, ExperimentConfig] | None:
    """The shipped config whose description ``config`` carries: the one of its name, else one it
    inherited the description from (``extends``); ``None`` for a description of the user's own."""
    named = SHIPPED_CONFIGS / f"{config.name}.toml"
    for path in (named, *sorted(p for p in SHIPPED_CONFIGS.glob("*.toml") if p != named)):
        if not path.is_file():
            continue
        try:
            base = load_config(path)
        except ConfigError:
            continue
        if base.description == config.description:
            return path, base
    return None


def run_description(config: ExperimentConfig) -> str:
    """The config's description, and where the run's settings differ from the shipped config
    that description was written for (``--set`` overrides, or a config that ``extends`` a
    shipped one and inherits its description: a ``--set actions.n=30`` run of a "90 sampled
    actions" config names ``actions.n = 30``), so a report never claims settings the run did
    not use. ``report.*`` settings, which change no result, are not named; a description of
    the user's own is kept as it is."""
    text = config.description
    found = _shipped_config_described(config) if text else None
    if found is None:
        return text
    shipped, base = found
    ours, theirs = json.loads(canonical_json(config)), json.loads(canonical_json(base))
    keys = [k for k in config_diff(ours, theirs) if k != "name" and not k.startswith("report.")]
    if not keys:
        return text

    def value(tree: dict, key: str) -> str:
        for part in key.split("."):
            tree = tree.get(part, "<absent>") if isinstance(tree, dict) else "<absent>"
        return json.dumps(tree)

    changed = ", ".join(f"`{k}` = {value(ours, k)} (the config: {value(theirs, k)})" for k in keys)
    return f"{text}\n\nThis run differs from `configs/{shipped.name}` in {changed}."
