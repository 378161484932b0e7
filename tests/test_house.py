"""The code speaks of the code: no issue numbers, dates, machine paths or work history in any
tracked source, config or document (a reader of a clone cannot follow any of them)."""

from __future__ import annotations

import re
import subprocess
from collections.abc import Iterable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SUFFIXES = ("*.py", "*.toml", "*.md")

_ORDINAL = "first|second|third|fourth|fifth|sixth|seventh|eighth|ninth|tenth|earlier|previous"
# kind -> pattern; each names a reference a clone cannot resolve.
PATTERNS = {
    "issue number": re.compile(r"\bissues? ?#?[0-9]+|\b(?:the|this|that) issue\b", re.IGNORECASE),
    "date": re.compile(r"\b(?:19|20)[0-9]{2}-[01][0-9]-[0-3][0-9]\b"),
    "machine path": re.compile(r"(?<![\w.~])/(?:work|root|home)/"),
    "outside docs": re.compile("shared" + "/docs"),  # split so this line is no match itself
    "work history": re.compile(rf"\b(?:{_ORDINAL}) session\b|\bwave [0-9]", re.IGNORECASE),
}
# (path, kind) pairs where a match is legitimate; keep it tiny and say why beside each.
ALLOWED: frozenset[tuple[str, str]] = frozenset()


def history_matches(files: Iterable[tuple[str, str]]) -> list[tuple[str, int, str, str]]:
    """(path, line number, kind, line) of every match in ``files``, (path, text) pairs."""
    found = []
    for path, text in files:
        for no, line in enumerate(text.splitlines(), 1):
            for kind, pattern in PATTERNS.items():
                if (path, kind) not in ALLOWED and pattern.search(line):
                    found.append((path, no, kind, line.strip()))
    return found


def tracked_files(root: Path) -> list[tuple[str, str]]:
    """(path, text) of every tracked *.py, *.toml and *.md file under ``root``."""
    try:
        out = subprocess.run(
            ["git", "ls-files", "-z", "--", *SUFFIXES],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: the tracked files are unknown")
    paths = [p for p in out.split("\0") if p and (root / p).is_file()]
    return [(p, (root / p).read_text(encoding="utf-8", errors="replace")) for p in paths]


def test_no_history_in_tracked_files():
    found = history_matches(tracked_files(ROOT))
    listing = "\n".join(f"{p}:{n}: [{k}] {line[:100]}" for p, n, k, line in found)
    assert not found, f"{len(found)} line(s) speak of the work, not the code:\n{listing}"


def test_the_scan_finds_each_kind_of_planted_line(tmp_path):
    # Assembled from pieces so this file does not match itself.
    planted = {
        "issue number": "# see iss" + "ue #12 for the reason",
        "issue number (unnamed)": "# the iss" + "ue asks for 5x",
        "date": "# measured 20" + "26-12-16 on the grid",
        "machine path": "DATA = '/wo" + "rk/runs/fg_sim/dataset.npz'",
        "outside docs": "# (../shar" + "ed/docs/scenario.md)",
        "work history": "# tuned in the fif" + "th session",
    }
    clean = "# the back-off fills unseen pairs (docs/design/backoff-and-smoothing.md)\n"
    (tmp_path / "planted.py").write_text(clean + "\n".join(planted.values()) + "\n")
    found = history_matches([("planted.py", (tmp_path / "planted.py").read_text())])
    assert sorted(k for _, _, k, _ in found) == sorted(k.split(" (")[0] for k in planted)
    assert all(n > 1 for _, n, _, _ in found)  # the clean first line matched nothing
