"""The README's Python snippet runs as written."""
import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_api_snippet_runs():
    text = README.read_text()
    block = re.search(r"<!-- api-snippet -->\s*```python\n(.*?)```", text, re.S)
    assert block, "README lost its API snippet"
    namespace = {}
    exec(compile(block.group(1), "README.md", "exec"), namespace)
    m = namespace["out"].metrics
    assert m.captured.shape == (1000,)
    assert float(m.captured.mean()) > 0.9
