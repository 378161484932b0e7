"""docs/results.md and docs/benchmarks.md, generated from run directories and benchmark outputs.

    python -m experiments results RUN_DIR [RUN_DIR ...] [--out docs/results.md]
        [--benchmarks JSON ...] [--benchmarks-out docs/benchmarks.md]

Without ``--out`` (``--benchmarks-out``) the document is printed, not written.

Every section is stamped with the config, the commit and the machine it came from (what the run
recorded with ``experiments.provenance`` in ``provenance.json``, older runs in ``summary.json``;
a benchmark JSON's ``stamp``), so that nothing in these documents is copied by hand. The tables are the report's own (``markdown``,
``sweep``, ``experiments.report.active``); only the stamps and the benchmark tables
are written here.
"""

from __future__ import annotations

import json
import math
import shlex
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from experiments.config import config_from_dict, run_description
from experiments.evaluate import MODE_TRAINING, records_of
from experiments.provenance import commit, machine
from experiments.records import EventsRecord
from experiments.report.markdown import learning_seconds, split_tables_markdown
from experiments.report.sweep import sweep_table
from experiments.rundir import RunDir

__all__ = [
    "ResultsError",
    "benchmarks_markdown",
    "results_command",
    "results_markdown",
    "run_kind",
    "write_results",
]

IDLE_LOAD = 0.5  # 1-min load average below which the machine counts as idle before a benchmark


class ResultsError(ValueError):
    """A run directory or benchmark output that cannot be read (the message names the file)."""


def _read(path: Path, what: str = "") -> Any:
    if not path.is_file():
        raise ResultsError(f"{path}: missing{what}")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise ResultsError(f"{path}: not JSON ({e})") from None


def run_kind(path: Path) -> str:
    """``experiment``, ``sweep`` or ``active``, by the files the run directory holds: a sweep's
    ``sweep.json`` or its config (the base config and the swept values, stored from its start),
    else an ``[active]`` table in the config."""
    if not (path / "config.json").is_file():
        raise ResultsError(f"{path / 'config.json'}: missing (not a run directory)")
    if (path / "sweep.json").is_file():
        return "sweep"
    config = _read(path / "config.json")
    if not isinstance(config, dict):
        raise ResultsError(f"{path / 'config.json'}: not a JSON object")
    if {"base", "sweep"} <= config.keys():
        return "sweep"
    return "active" if config.get("active") else "experiment"


# --------------------------------------------------------------------------- stamps


def _commit_text(c: dict[str, Any] | None) -> str:
    if not c:
        return "commit not recorded"
    return f"commit `{c['sha'][:12]}`" + (" (uncommitted changes)" if c.get("dirty") else "")


def _machine_text(m: dict[str, Any] | None) -> str:
    if not m:
        return "machine not recorded"
    text = f"{m['cpu']}, {m['cores']} cores"
    if m.get("usable_cores") not in (None, m["cores"]):
        text += f" ({m['usable_cores']} usable)"
    text += f", {m['system']}, Python {m['python']}"
    if m.get("devices"):
        text += f", JAX {m.get('jax_backend')} ({', '.join(m['devices'])})"
    return text


def _load_text(start: Sequence[float] | None, end: Sequence[float] | None, cores: Any) -> str:
    if not start:
        return "load not recorded"
    text = f"load average (1 min) {start[0]:.2f} at the start"
    if end:
        text += f", {end[0]:.2f} at the end"
    idle = start[0] < IDLE_LOAD
    return text + (f" on {cores} cores" if cores else "") + (": idle" if idle else ": busy")


def _provenance(path: Path) -> dict[str, Any]:
    """What the run recorded about where it ran: ``provenance.json``, else ``summary.json``'s
    ``provenance`` (empty when neither has it)."""
    if (path / "provenance.json").is_file():
        return _read(path / "provenance.json")
    if (path / "summary.json").is_file():
        return _read(path / "summary.json").get("provenance") or {}
    return {}


def _stamp(name: str, description: str, prov: dict[str, Any], extra: str, files: str) -> list[str]:
    """The section's stamp: config, commit, machine, ``extra`` (wall time and the like) and
    ``files``, the run directory's files that hold its report and figures."""
    m = prov.get("machine")
    lines = [
        f"Config `{name}`" + (f": {description}" if description else ""),
        "",
        f"- code: {_commit_text(prov.get('commit'))}",
        f"- machine: {_machine_text(m)}"
        + (
            f"; load average (1 min) {prov['load_average'][0]:.2f} as the report was written"
            if prov.get("load_average")
            else ""
        ),
        f"- {extra}",
        f"- in the run directory: {files}",
        "",
    ]
    return lines


def _demote(lines: Sequence[str], by: int) -> list[str]:
    """Headings ``by`` levels deeper, images dropped (they live in the run directory)."""
    out: list[str] = []
    for line in lines:
        if line.startswith("![") or (not line and out and not out[-1]):
            continue
        out.append("#" * by + line if line.startswith("#") else line)
    return out


# --------------------------------------------------------------------------- run directories


def _wall(timings: dict[str, float]) -> str:
    if not timings:
        return "wall time not recorded"
    parts = ", ".join(f"{k} {v:.1f}" for k, v in timings.items())
    return f"wall time {sum(timings.values()):.1f} s ({parts})"


def _experiment(path: Path) -> list[str]:
    cfg = _read(path / "config.json")
    ev = EventsRecord.from_dict(_read(path / "events.json"))
    records = records_of(_read(path / "evaluation.json"))
    timings = _read(path / "timings.json") if (path / "timings.json").is_file() else {}
    e = cfg.get("evaluation", {})
    lines = [f"## {cfg['name']} (`{path.name}`)", ""]
    lines += _stamp(
        cfg["name"],
        run_description(config_from_dict(cfg, str(path / "config.json"))),
        _provenance(path),
        f"{_wall(timings)}; {e.get('folds')} folds, seed {e.get('seed')}",
        "`report.html` (the report with its figures), `report.md`",
    )
    if not any(r.mode != MODE_TRAINING for r in records):
        return [
            *lines,
            "`[evaluation] folds = 0`: no held-out evaluation, only the training fit.",
            "",
        ]
    tables = split_tables_markdown(records, ev, learning_seconds(RunDir(path), ev), verdicts=True)
    return [*lines, *_demote(tables[2:], 0)]  # the section's heading replaces the tables'


def _sweep(path: Path) -> list[str]:
    from experiments.sweep import Sweep

    spec = _read(path / "config.json")
    data = _read(path / "sweep.json")
    base = config_from_dict(spec["base"], str(path / "config.json"))
    options = spec.get("options", {})
    stages, agg = options.get("stages", "all"), options.get("aggregate")
    sweep = Sweep(str(path), base, tuple(data["keys"]), (), (), stages, agg)
    rows = data["rows"]
    table = sweep_table(sweep, rows)
    seconds = data.get("seconds_this_invocation")
    if seconds is None:  # stages = "all": the sum of its runs' stages
        runs = [path / str(r["run"]) / "timings.json" for r in rows]
        seconds = sum(sum(_read(t).values()) for t in runs if t.is_file()) if rows else None
    wall = f"wall time {seconds:.1f} s" if seconds is not None else "wall time not recorded"
    lines = [f"## sweep {base.name} (`{path.name}`)", ""]
    prov = _provenance(path) or (_provenance(path / str(rows[0]["run"])) if rows else {})
    first = f"`{rows[0]['run']}`" + (", …" if len(rows) > 1 else "") if rows else "none yet"
    lines += _stamp(
        base.name,
        run_description(base),
        prov,
        f"{wall}; {len(rows)} run{'' if len(rows) == 1 else 's'}",
        f"`sweep.md` (this table; a sweep draws no figures), each run's own report in its "
        f"directory ({first})",
    )
    return [*lines, table, ""]


def _floats(obj: Any, key: str = "") -> Any:
    """summary.json's statistics with null read back as NaN (JSON has no NaN; the active
    report formats every mean, sd and p as a float)."""
    if isinstance(obj, dict):
        return {k: _floats(v, k) for k, v in obj.items()}
    if isinstance(obj, list):
        return [math.nan if v is None else _floats(v) for v in obj]
    return math.nan if obj is None and key in ("mean", "sd", "p") else obj


def _pool(path: Path):
    """The active run's stored pool (for the table of what each strategy picked), or ``None``
    where the run directory holds none."""
    import mjx_polyflap as mp

    pool = path / "active" / "pool.npz"
    if not pool.is_file():
        return None
    try:
        return mp.load_dataset(pool)
    except ValueError as e:
        raise ResultsError(
            f"{e} (rerun the run's config on it to simulate the pool again)"
        ) from None


def _active(path: Path) -> list[str]:
    from experiments.report.active import report_markdown
    from experiments.summary import ActiveSummary

    config = config_from_dict(_read(path / "config.json"), str(path / "config.json"))
    d = _read(path / "summary.json")
    summary = ActiveSummary(
        **{
            **d,
            "out_dir": path,
            "strategies": tuple(d["strategies"]),
            "seeds": tuple(d["seeds"]),
            "files": tuple(d["files"]),
            "curves": _floats(d["curves"]),
            "comparison": _floats(d["comparison"]),
        }
    )
    text = report_markdown(config, summary, _pool(path))
    description = run_description(config)
    # after the title and the description, which the stamp gives
    body = text.splitlines()[4 + description.count("\n") :]
    lines = [f"## Active learning: {config.name} (`{path.name}`)", ""]
    lines += _stamp(
        config.name,
        description,
        _provenance(path),
        f"wall time {summary.seconds:.1f} s; seeds {list(summary.seeds)}",
        "`report.md` (the report with its figures: `learning_curves.png`, `curves/`)",
    )
    return [*lines, *_demote(body, 1)]


_SECTIONS = {"experiment": _experiment, "sweep": _sweep, "active": _active}


def _generated(command: str) -> list[str]:
    return [
        f"Generated by `{command}` at {_commit_text(commit())} on {_machine_text(machine(False))}"
        ". Do not edit by hand: rerun the command.",
        "",
    ]


def results_markdown(run_dirs: Sequence[str | Path], command: str) -> str:
    """docs/results.md: one stamped section per run directory (experiment, sweep or active)."""
    lines = ["# Results", "", *_generated(command)]
    lines += [
        "Each section: the config, the commit and the machine the run recorded, then its results "
        "tables as the run's own report writes them (its stamp names the run directory's "
        "files that hold the report and its figures).",
        "",
    ]
    for d in run_dirs:
        path = Path(d)
        if not path.is_dir():
            raise ResultsError(f"{path}: not a directory")
        lines += _SECTIONS[run_kind(path)](path)
    return "\n".join(lines).rstrip() + "\n"


# --------------------------------------------------------------------------- benchmarks


def _cell(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return "–" if math.isnan(v) else f"{v:.4g}"
    if isinstance(v, list) and not v:
        return "–"
    if isinstance(v, list) and all(isinstance(x, int | float) for x in v):
        return ", ".join(_cell(x) for x in v)
    return str(v).replace("|", "\\|").replace("\n", " ")


def _scalar(v: Any) -> bool:
    return not isinstance(v, dict | list) or all(isinstance(x, int | float) for x in v)


def _flat(row: dict[str, Any], prefix: str = "") -> tuple[dict[str, Any], set[str]]:
    """Nested dicts as dotted keys; (the scalar fields, the names of the others)."""
    flat, left = {}, set()
    for k, v in row.items():
        if isinstance(v, dict):
            f, other = _flat(v, f"{prefix}{k}.")
            flat.update(f)
            left |= other
        elif _scalar(v):
            flat[prefix + k] = v
        else:
            left.add(prefix + k)
    return flat, left


MAX_COLUMNS = 10  # a wider table is written transposed: one row per field, one column per row


def _table(rows: Sequence[dict[str, Any]]) -> list[str]:
    flats = [_flat(r) for r in rows]
    cols = list(dict.fromkeys(k for f, _ in flats for k in f))
    nested = sorted(set().union(*(o for _, o in flats)))
    if len(cols) <= MAX_COLUMNS:
        lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        lines += ["| " + " | ".join(_cell(f.get(k)) for k in cols) + " |" for f, _ in flats]
    else:
        names = [f"row {i + 1}" for i in range(len(flats))]
        named = sorted(cols, key=lambda k: k.rsplit(".", 1)[-1] not in ("case", "name", "fit"))
        for k in named:  # a field that tells the rows apart names them, "case" or "name" first
            vals = [f.get(k) for f, _ in flats]
            if all(isinstance(v, str) for v in vals) and len(set(vals)) == len(vals):
                names = vals
                break
        lines = [
            "| field | " + " | ".join(map(_cell, names)) + " |",
            "|---" * (len(names) + 1) + "|",
        ]
        lines += [f"| {k} | " + " | ".join(_cell(f.get(k)) for f, _ in flats) + " |" for k in cols]
    if nested:
        lines += ["", "Fields not shown (lists): " + ", ".join(f"`{k}`" for k in nested) + "."]
    return lines


def _command_text(command: str) -> str:
    """The command with every absolute path reduced to its file name (no machine paths)."""
    return shlex.join(Path(t).name if t.startswith("/") else t for t in shlex.split(command))


def _benchmark(path: Path) -> list[str]:
    data = _read(path)
    if isinstance(data, list):
        data = {"results": data}
    stamp = data.pop("stamp", None) or {}
    lines = [f"## {path.stem}", ""]
    lines += [
        f"- command: `{_command_text(stamp['command'])}`"
        if stamp.get("command")
        else "- command not recorded",
        f"- code: {_commit_text(stamp.get('commit'))}",
        f"- machine: {_machine_text(stamp.get('machine'))}",
        "- "
        + _load_text(
            stamp.get("load_average"),
            stamp.get("load_average_end"),
            (stamp.get("machine") or {}).get("cores"),
        ),
        "",
    ]
    for key, value in data.items():
        if isinstance(value, list) and value and all(isinstance(r, dict) for r in value):
            lines += [f"### {key}", "", *_table(value), ""]
        elif isinstance(value, dict) and value:
            flat = _flat(value)[0]
            if flat:
                lines += [f"### {key}", "", "| key | value |", "|---|---|"]
                lines += [f"| {k} | {_cell(v)} |" for k, v in flat.items()]
                lines.append("")
    return lines


def benchmarks_markdown(outputs: Sequence[str | Path], command: str) -> str:
    """docs/benchmarks.md: one stamped section per benchmark JSON output, its tables as stored."""
    lines = ["# Benchmarks", "", *_generated(command)]
    lines += [
        f"Each section: the command that measured it, the commit, the machine and its 1-min load "
        f"average before and after (idle: below {IDLE_LOAD} before the benchmark started), "
        "then every table of its JSON output.",
        "",
    ]
    for p in outputs:
        lines += _benchmark(Path(p))
    return "\n".join(lines).rstrip() + "\n"


# --------------------------------------------------------------------------- the documents


def _as_given(path: str | Path) -> str:
    """A path for the stamp: as the user gave it where relative, its file name where absolute
    (no machine paths in the documents)."""
    return Path(path).name if Path(path).is_absolute() else str(path)


def results_command(
    run_dirs: Sequence[str | Path],
    benchmarks: Sequence[str | Path] = (),
    *,
    out: str | Path | None = None,
    benchmarks_out: str | Path | None = None,
) -> str:
    """The command line that regenerates the documents, as printed under their title: the run
    directories, benchmark outputs and output files as given (absolute ones by file name)."""
    cmd = ["python", "-m", "experiments", "results", *map(_as_given, run_dirs)]
    if run_dirs and out is not None:
        cmd += ["--out", _as_given(out)]
    if benchmarks:
        cmd += ["--benchmarks", *map(_as_given, benchmarks)]
        if benchmarks_out is not None:
            cmd += ["--benchmarks-out", _as_given(benchmarks_out)]
    return shlex.join(cmd)


def write_results(
    run_dirs: Sequence[str | Path],
    *,
    out: str | Path | None = None,
    benchmarks: Sequence[str | Path] = (),
    benchmarks_out: str | Path | None = None,
) -> list[tuple[Path | None, str]]:
    """(file, Markdown) of docs/results.md from `run_dirs` (if any) and of docs/benchmarks.md
    from `benchmarks` (if any), each written to `out` / `benchmarks_out` where given; the file
    is ``None`` (nothing written) where not, for the caller to print. Nothing is written unless
    every input reads; raises ResultsError (or ConfigError) naming the unreadable input, or when
    given none."""
    if not run_dirs and not benchmarks:
        raise ResultsError("results: give at least one RUN_DIR or --benchmarks JSON")
    command = results_command(run_dirs, benchmarks, out=out, benchmarks_out=benchmarks_out)
    docs: list[tuple[Path | None, str]] = []
    if run_dirs:
        docs.append((None if out is None else Path(out), results_markdown(run_dirs, command)))
    if benchmarks:
        path = None if benchmarks_out is None else Path(benchmarks_out)
        docs.append((path, benchmarks_markdown(benchmarks, command)))
    for path, text in docs:
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text, encoding="utf-8")
    return docs
