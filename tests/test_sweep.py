"""Sweep grids: the nested, dotted and quoted TOML forms are one grid, and every cell of the
field-disturbance study's sweeps is a valid configuration."""

from pathlib import Path

import dubins_jax
from dubins_jax.config import load_toml
from dubins_jax.sweep import make_grid


def grid_of(tmp_path, text):
    p = tmp_path / "g.toml"
    p.write_text(text)
    _, grid = load_toml(p, allow_grid=True, check=False)
    return make_grid(grid, [])


def test_nested_dotted_and_quoted_grid_keys_are_one_grid(tmp_path):
    forms = [
        "[grid.vehicle]\nturn_radius = [1.0, 2.0]\n[grid.tracker]\nlookahead = [0, 5]\n",
        "[grid]\nvehicle.turn_radius = [1.0, 2.0]\ntracker.lookahead = [0, 5]\n",
        '[grid]\n"vehicle.turn_radius" = [1.0, 2.0]\n"tracker.lookahead" = [0, 5]\n',
        '[grid]\n"vehicle.turn_radius" = [1.0, 2.0]\n[grid.tracker]\nlookahead = [0, 5]\n',
        "grid = { vehicle = { turn_radius = [1.0, 2.0] }, tracker = { lookahead = [0, 5] } }\n",
    ]
    grids = [grid_of(tmp_path, f) for f in forms]
    assert all(g == grids[0] for g in grids), grids
    assert grids[0].keys == ("vehicle.turn_radius", "tracker.lookahead")
    assert grids[0].cells()[1] == {"vehicle.turn_radius": 1.0, "tracker.lookahead": 5}
    # top-level keys and sections mix, in the file's order
    g = grid_of(tmp_path, "[grid]\nseed = [0, 1]\n[grid.clf]\neps = [0.5, 1.0]\n")
    assert g.keys == ("seed", "clf.eps") and len(g.cells()) == 4


def test_every_cell_of_the_field_disturbance_studys_sweeps_validates():
    # studies/f_field_disturbances.sh's seven sweeps: every cell's config is valid (no rollout)
    import shlex

    from dubins_jax.config import load_toml
    from dubins_jax.sweep import cell_configs, make_grid

    studies = Path(__file__).resolve().parents[1] / "studies"
    base, file_grid = load_toml(studies / "f_field_disturbances.toml", allow_grid=True)
    g0 = "disturbance.measurement_sigma=[0,0,0]"
    runs = [
        shlex.split(line.replace('"$G0"', g0))[2:]
        for line in (studies / "f_field_disturbances.sh").read_text().splitlines()
        if line.startswith("run ")
    ]
    assert len(runs) == 7
    n_cells = 0
    for args in runs:
        flags = [args[i + 1] for i, a in enumerate(args) if a == "--grid"]
        cells = cell_configs(base, make_grid(file_grid, flags))
        n_cells += len(cells)
        assert all(set(c.controllers) == set(dubins_jax.CONTROLLERS) for c in cells)
    assert n_cells == 23
