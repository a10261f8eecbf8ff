"""No public name of the package is both a function (or any other non-module value) and a
submodule: otherwise `from dubins_jax.rare_events import falsify` gives one or the other
depending on what was imported first (importing a submodule binds its name on the package)."""

import importlib
import pkgutil

import dubins_jax


def _packages():
    """Every package of dubins_jax, its submodules imported (`__main__` runs the command line)."""
    out, todo = [], [dubins_jax]
    while todo:
        pkg = todo.pop()
        out.append(pkg)
        for info in pkgutil.iter_modules(pkg.__path__):
            if info.name.startswith("_"):
                continue
            module = importlib.import_module(f"{pkg.__name__}.{info.name}")
            if info.ispkg:
                todo.append(module)
    return out


def test_no_public_function_shares_its_name_with_a_submodule():
    clashes = []
    for pkg in _packages():
        submodules = {info.name for info in pkgutil.iter_modules(pkg.__path__) if not info.name.startswith("_")}
        for name in sorted(set(getattr(pkg, "__all__", ())) & submodules):
            clashes.append(f"{pkg.__name__}.{name}: in __all__ and a submodule")
        for name in sorted(submodules):
            value = getattr(pkg, name, None)
            if value is not None and value is not importlib.import_module(f"{pkg.__name__}.{name}"):
                clashes.append(f"{pkg.__name__}.{name}: a {type(value).__name__} and a submodule")
    assert not clashes, clashes


def test_the_names_that_shared_one_are_the_functions():
    from dubins_jax.controllers import loiter_clf, open_loop
    from dubins_jax.planning import plan
    from dubins_jax.rare_events import falsify

    assert all(callable(f) and not hasattr(f, "__path__") and type(f).__name__ == "function" for f in (falsify, plan))
    assert type(loiter_clf).__name__ == type(open_loop).__name__ == "function"
    assert type(dubins_jax.rollout).__name__ == "function"
