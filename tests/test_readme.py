"""The README's library example runs as written (in a scratch directory)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_readme_library_example_runs(tmp_path, monkeypatch):
    text = (ROOT / "README.md").read_text()
    section = text.split("## Using the libraries", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)  # the README's own code
    m, result = namespace["m"], namespace["result"]
    assert m.n_states >= 2 and result.stop_reason
    assert (tmp_path / "pushes.npz").exists() and any((tmp_path / "ckpt").iterdir())
