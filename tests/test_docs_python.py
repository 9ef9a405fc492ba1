"""The Python example of docs/experiments.md ("From Python"), run as written."""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

DOC = Path(__file__).resolve().parents[1] / "docs" / "experiments.md"


def example() -> str:
    text = DOC.read_text()
    section = text[text.index("## From Python"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_the_documented_python_example_runs_and_does_what_it_says(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("SIMSCHED_CACHE", str(tmp_path / "cache"))
    names: dict = {}
    exec(compile(example(), str(DOC), "exec"), names)  # noqa: S102  (the docs' own code)
    assert len(names["times"]) == 5 and (names["times"] > 0).all()
    assert names["tables"].task_iterations == [0, 1, 2, 3, 4]
    assert (tmp_path / "results" / "runs" / "python-example" / "run.json").is_file()
    assert len(names["res"].ran) == 8 and names["best"] in names["res"].summaries
    assert names["fig"].axes  # a figure was drawn
