"""The code in docs/embedding.md and README.md runs as written."""

import re
from pathlib import Path

ROOT = Path(__file__).parent.parent


def first_python_block(name: str) -> str:
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / name).read_text(), re.S)
    assert blocks, f"{name} lost its example"
    return blocks[0]


def test_embedding_example_runs(capsys):
    exec(compile(first_python_block("docs/embedding.md"), "docs/embedding.md", "exec"), {})
    out = capsys.readouterr().out.split("\n")
    assert out[0] == "(3, 2)" and out[1] == "(2, 2)"


def test_readme_example_runs(capsys):
    """The same program as embedding.md's first one, so it comes from the session's compilation cache."""
    exec(compile(first_python_block("README.md"), "README.md", "exec"), {})
    assert capsys.readouterr().out.split("\n")[0] == "(3, 2)"
