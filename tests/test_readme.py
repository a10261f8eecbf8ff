"""The README's snippets run as written: the Python API snippet, and the user-controller example
in a study and a sweep."""

import re
from pathlib import Path

import h5py
import numpy as np

from dubins_jax.cli import main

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


def test_the_readme_example_runs_in_a_study_and_a_sweep(tmp_path, capsys):
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    module = re.search(r"<!-- user-controller-module -->\s*```python\n(.*?)```", text, re.S).group(1)
    toml = re.search(r"<!-- user-controller-toml -->\s*```toml\n(.*?)```", text, re.S).group(1)
    assert len(module.strip().splitlines()) < 25
    (tmp_path / "my_controllers.py").write_text(module)
    cfg = tmp_path / "heading.toml"
    cfg.write_text(toml)
    small = ["--set", "samples=64", "--set", "horizon=15.0", "--no-progress"]
    assert main(["study", str(cfg), "--out", str(tmp_path / "heading.h5"), *small]) == 0
    with h5py.File(tmp_path / "heading.h5", "r") as fh:
        assert {"clf", "mclf", "heading_p"} <= set(fh)
        assert float(np.mean(fh["heading_p"]["captured"][()])) == 1.0
    assert main(["sweep", str(cfg), "--grid", "gains.heading_p.k=0.5,2", "--out", str(tmp_path / "k"), *small]) == 0
