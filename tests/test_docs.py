"""The code in docs/embedding.md runs as written."""

import re
from pathlib import Path


def test_embedding_example_runs(capsys):
    text = (Path(__file__).parent.parent / "docs" / "embedding.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks, "docs/embedding.md lost its example"
    exec(compile(blocks[0], "docs/embedding.md", "exec"), {})
    out = capsys.readouterr().out.split("\n")
    assert out[0] == "(3, 2)" and out[1] == "(2, 2)"
