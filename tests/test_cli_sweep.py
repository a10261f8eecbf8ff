"""`dubins-jax sweep`: bad grid tables refused in one line before anything is created, the
summary table's layout, and a sweep over a user controller's gain."""

from pathlib import Path

import h5py
import pytest

from dubins_jax.cli import main

BAD_GRIDS = {
    "unknown_section": (
        "[grid.wing]\nspan = [1, 2]",
        ["grid.wing", "not a configuration section", "[grid.tracker]", '"tracker.lookahead"'],
    ),
    "unknown_key": ("[grid.tracker]\nlookahed = [1, 2]", ["tracker.lookahed", "unknown key"]),
    "missing_section": ("[grid]\nturn_radius = [1, 2]", ["turn_radius", "did you mean vehicle.turn_radius"]),
    "not_a_list": (
        "[grid.tracker]\nlookahead = 5",
        ["tracker.lookahead = 5", "non-empty list", "tracker.lookahead = [5, 10]"],
    ),
    "empty": ('[grid]\n"clf.eps" = []', ["clf.eps", "non-empty list"]),
    "twice": (
        '[grid]\n"tracker.lookahead" = [0]\n[grid.tracker]\nlookahead = [5]',
        ["tracker.lookahead", "given twice"],
    ),
    "too_deep": ("[grid.tracker.deep]\nx = [1]", ["grid.tracker.deep", "not a configuration section"]),
    "not_a_table": ("grid = [1, 2]", ["grid", "table"]),
}


@pytest.mark.parametrize("name", sorted(BAD_GRIDS))
def test_bad_grid_tables_are_one_line_naming_the_key(tmp_path, capsys, name):
    text, words = BAD_GRIDS[name]
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    out = tmp_path / "new" / "o.h5"
    assert main(["sweep", str(cfg), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    for w in words:
        assert w in err[0], (w, err[0])
    assert not out.parent.exists()  # refused before anything was created


def test_summary_reads_into_a_dataframe_layout(tmp_path, cfg_file):
    # pandas is not a dependency; the compound dataset is a structured array it reads as is.
    out = tmp_path / "sw.h5"
    # all of SMALL's samples, not fewer: the programs the other studies compiled, from the cache
    assert (
        main(
            [
                "sweep",
                str(cfg_file),
                "--out",
                str(out),
                "--grid",
                "tracker.heading_sign=corrected,paper",
                "--set",
                'controllers=["mclf"]',
                "--no-progress",
            ]
        )
        == 0
    )
    with h5py.File(out) as fh:
        t = fh["summary"][()]
    assert list(t["tracker.heading_sign"]) == [b"corrected", b"paper"]
    assert list(t["controller"]) == [b"mclf", b"mclf"]
    assert Path(str(out) + "").exists()


def test_a_sweep_over_a_user_gain(project, capsys):
    folder, cfg = project
    out = folder / "sweep"
    assert main(["sweep", str(cfg), "--out", str(out), "--no-progress", "--grid", "gains.heading_p.k=0.3,2.0"]) == 0
    table = capsys.readouterr().out
    assert "gains.heading_p.k" in table and "heading_p" in table
