"""Every docstring example of the library runs as a doctest (with the public names in scope)."""

import doctest
import importlib
import pkgutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dubins_jax

MODULES = sorted(
    m.name for m in pkgutil.walk_packages(dubins_jax.__path__, "dubins_jax.") if m.name != "dubins_jax.__main__"
)
PUBLIC = {name: getattr(dubins_jax, name) for name in dubins_jax.__all__}


def _examples(name):
    module = importlib.import_module(name)
    globs = {**PUBLIC, "jax": jax, "jnp": jnp, "np": np, **vars(module)}
    return [
        t
        for t in doctest.DocTestFinder(exclude_empty=True).find(module, name, globs=globs)
        if t.examples and t.name.startswith(name)
    ]


WITH_EXAMPLES = [name for name in MODULES if _examples(name)]


def test_the_library_has_docstring_examples():
    assert len(WITH_EXAMPLES) >= 10


@pytest.mark.parametrize("name", WITH_EXAMPLES)
def test_docstring_examples_run(name):
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    for test in _examples(name):
        runner.run(test)
    assert runner.failures == 0, f"{runner.failures} failing example(s) in {name} (see the output above)"
