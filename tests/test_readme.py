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


def _guide_python_block():
    guide = README.parent / "docs" / "guides" / "own-controller.md"
    block = re.search(r"```python\n(s = dj\.load_study.*?)```", guide.read_text(), re.S)
    assert block, "the own-controller guide lost its load_study snippet"
    return block.group(1)


def test_the_readme_controller_from_python_gives_the_studys_metrics_and_a_gradient(tmp_path, monkeypatch):
    """The README's module and TOML (whose [gains.heading_p] sets k = 2, not the default 1.5),
    then the guide's Python path as written (load_study, import the module, rollout_batch of
    the module's unnamed controller): the metrics are `dubins-jax study`'s on the same file,
    and a gradient with respect to the TOML's gain is not zero."""
    import sys

    import jax

    import dubins_jax as dj

    text = README.read_text()
    module = re.search(r"<!-- user-controller-module -->\s*```python\n(.*?)```", text, re.S).group(1)
    toml = re.search(r"<!-- user-controller-toml -->\s*```toml\n(.*?)```", text, re.S).group(1)
    assert "k = 2.0" in toml and "k: float = 1.5" in module  # the TOML's gain is not the default
    (tmp_path / "my_controllers.py").write_text(module)
    (tmp_path / "heading.toml").write_text(toml.replace("samples = 1000", "samples = 64\nhorizon = 15.0"))
    monkeypatch.chdir(tmp_path)
    monkeypatch.delitem(sys.modules, "my_controllers", raising=False)  # another test's module of that name
    namespace = {"dj": dj}
    try:
        exec(compile(_guide_python_block(), "own-controller.md", "exec"), namespace)
        assert namespace["my_controllers"].heading_p.name is None  # the README's object has no name
        assert main(["study", "heading.toml", "--out", "heading.h5", "--no-progress"]) == 0
        s, out = namespace["s"], namespace["out"]
        with h5py.File("heading.h5", "r") as fh:
            for name in ("final_error", "control_cost", "captured", "reached", "t_reach"):
                np.testing.assert_array_equal(
                    np.asarray(getattr(out.metrics, name)), fh["heading_p"][name][()], err_msg=name
                )
        args = (s.starts, s.keys, s.reference, s.n_steps)
        opts = dict(window=s.window, noisy=s.noisy, noise_kind=s.noise_kind)
        # the study's own controller, named, is the same run
        named = dj.rollout_batch(s.controllers["heading_p"], s.params, *args, **opts).metrics
        np.testing.assert_array_equal(np.asarray(named.final_error), np.asarray(out.metrics.final_error))
        # the defaults (k = 1.5) fly differently, so the equality above says which gains ran
        fresh = namespace["my_controllers"].heading_p._replace(name="fresh")
        defaults = dj.rollout_batch(fresh, s.params, *args, **opts).metrics
        assert not np.array_equal(np.asarray(defaults.final_error), np.asarray(out.metrics.final_error))

        def cost(k):
            gains = {**s.params.gains, "heading_p": s.params.gains["heading_p"]._replace(k=k)}
            ctrl = namespace["my_controllers"].heading_p
            return dj.rollout_batch(ctrl, s.params._replace(gains=gains), *args, **opts).metrics.control_cost.sum()

        grad = jax.grad(cost)(s.params.gains["heading_p"].k)
        assert np.isfinite(float(grad)) and float(grad) != 0.0
    finally:
        sys.modules.pop("my_controllers", None)
