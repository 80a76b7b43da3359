"""The README's API example runs, and the README's set-up commands are the ones CI runs."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_api_example_runs(capsys):
    text = (ROOT / "README.md").read_text()
    block = re.search(r"<!-- api-example -->\s*```python\n(.*?)```", text, re.S).group(1)
    assert 5 <= len(block.strip().splitlines()) <= 12
    exec(compile(block, "README.md", "exec"), {})
    assert "ACL at 30 deg" in capsys.readouterr().out


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    command = "pip install -q -e '.[test]' && python -m pytest -q"
    assert command in readme and command in ci
