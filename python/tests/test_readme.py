"""The README's "From Python" example (its ```python block), run as written from the root."""

import os
import re


def test_readme_python_example(root, monkeypatch, capsys):
    text = (root / "README.md").read_text()
    section = text[text.index("## From Python"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    assert len(code.strip().splitlines()) <= 6
    monkeypatch.chdir(root)
    exec(compile(code, "README.md", "exec"), {})
    out = capsys.readouterr().out
    assert "converged" in out
