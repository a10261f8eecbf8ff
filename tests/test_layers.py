"""The import graph of `dubins_jax`: the layers of pyproject.toml's import-linter contracts
hold (each module imports only the layers below it; the library never imports the command
line), and no module imports itself back through any chain of imports."""

import os
import subprocess
import sys

import grimp

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

_LINT = (
    "import sys\n"
    "from importlinter.cli import lint_imports\n"
    "sys.exit(lint_imports(config_filename='pyproject.toml', no_cache=True, no_logo=True))\n"
)


def test_the_import_linter_contracts_hold():
    """pyproject.toml's [tool.importlinter]: the layers from cli down to dynamics (an upward
    import breaks them), and the package's __init__ never importing cli."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    r = subprocess.run([sys.executable, "-c", _LINT], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-6000:] + r.stderr[-2000:]
    assert "0 broken" in r.stdout, r.stdout[-6000:]


def _cycles(graph) -> list:
    """The strongly connected components of more than one module (or a module importing
    itself) in the graph of direct imports: each holds at least one cycle."""
    edges = {m: sorted(graph.find_modules_directly_imported_by(m)) for m in sorted(graph.modules)}
    index, low, on_stack, stack, found = {}, {}, set(), [], []
    for start in edges:  # Tarjan's algorithm, iteratively (no recursion limit)
        if start in index:
            continue
        work = [(start, iter(edges[start]))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(edges[w])))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    component = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        component.append(w)
                        if w == v:
                            break
                    if len(component) > 1 or v in edges[v]:
                        found.append(sorted(component))
    return found


def test_no_module_imports_itself_back():
    """Every import counts, a function's own included: a cycle means a piece sits in the
    wrong module."""
    graph = grimp.build_graph("dubins_jax", cache_dir=None)
    assert len(graph.modules) > 50  # the whole package, not a stray copy
    cycles = _cycles(graph)
    detail = []
    for component in cycles:
        first, *rest = component
        chain = graph.find_shortest_chain(importer=first, imported=rest[0]) if rest else (first, first)
        back = graph.find_shortest_chain(importer=rest[0], imported=first) if rest else ()
        detail.append(f"{component}: {' -> '.join(chain or ())} and back {' -> '.join(back or ())}")
    assert not cycles, "import cycles:\n" + "\n".join(detail)


def test_the_cycle_check_finds_a_cycle():
    """The check above is not vacuous."""
    graph = grimp.ImportGraph()
    for m in ("p", "p.a", "p.b", "p.c"):
        graph.add_module(m)
    graph.add_import(importer="p.a", imported="p.b")
    graph.add_import(importer="p.b", imported="p.c")
    graph.add_import(importer="p.c", imported="p.a")
    assert _cycles(graph) == [["p.a", "p.b", "p.c"]]
    graph.remove_import(importer="p.c", imported="p.a")
    assert _cycles(graph) == []
