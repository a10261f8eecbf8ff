"""Sweep grids in TOML (nested and quoted forms), the README's complete example config, output
folders that study and sweep create, and the progress bar (compiling, rate without compilation)."""
import io
import re
from pathlib import Path

import h5py
import pytest

from dubins_jax import progress
from dubins_jax.cli import main
from dubins_jax.config import Config, ConfigError, known_keys, load_toml
from dubins_jax.sweep import make_grid

from test_study_cli import SMALL

README = Path(__file__).resolve().parents[1] / "README.md"
SECTIONS = ("vehicle", "orbit", "start", "disturbance", "clf", "tracker", "tvlqr", "vector_field",
            "pure_pursuit", "kanayama", "planner")


def grid_of(tmp_path, text):
    p = tmp_path / "g.toml"
    p.write_text(text)
    _, grid = load_toml(p, allow_grid=True, check=False)
    return make_grid(grid, [])


def test_nested_dotted_and_quoted_grid_keys_are_one_grid(tmp_path):
    forms = [
        '[grid.vehicle]\nturn_radius = [1.0, 2.0]\n[grid.tracker]\nlookahead = [0, 5]\n',
        '[grid]\nvehicle.turn_radius = [1.0, 2.0]\ntracker.lookahead = [0, 5]\n',
        '[grid]\n"vehicle.turn_radius" = [1.0, 2.0]\n"tracker.lookahead" = [0, 5]\n',
        '[grid]\n"vehicle.turn_radius" = [1.0, 2.0]\n[grid.tracker]\nlookahead = [0, 5]\n',
        'grid = { vehicle = { turn_radius = [1.0, 2.0] }, tracker = { lookahead = [0, 5] } }\n',
    ]
    grids = [grid_of(tmp_path, f) for f in forms]
    assert all(g == grids[0] for g in grids), grids
    assert grids[0].keys == ("vehicle.turn_radius", "tracker.lookahead")
    assert grids[0].cells()[1] == {"vehicle.turn_radius": 1.0, "tracker.lookahead": 5}
    # top-level keys and sections mix, in the file's order
    g = grid_of(tmp_path, '[grid]\nseed = [0, 1]\n[grid.clf]\neps = [0.5, 1.0]\n')
    assert g.keys == ("seed", "clf.eps") and len(g.cells()) == 4


BAD_GRIDS = {
    "unknown_section": ('[grid.wing]\nspan = [1, 2]', ["grid.wing", "not a configuration section",
                                                       "[grid.tracker]", '"tracker.lookahead"']),
    "unknown_key": ('[grid.tracker]\nlookahed = [1, 2]', ["tracker.lookahed", "unknown key"]),
    "missing_section": ('[grid]\nturn_radius = [1, 2]', ["turn_radius", "did you mean vehicle.turn_radius"]),
    "not_a_list": ('[grid.tracker]\nlookahead = 5', ["tracker.lookahead = 5", "non-empty list",
                                                     "tracker.lookahead = [5, 10]"]),
    "empty": ('[grid]\n"clf.eps" = []', ["clf.eps", "non-empty list"]),
    "twice": ('[grid]\n"tracker.lookahead" = [0]\n[grid.tracker]\nlookahead = [5]', ["tracker.lookahead",
                                                                                    "given twice"]),
    "too_deep": ('[grid.tracker.deep]\nx = [1]', ["grid.tracker.deep", "not a configuration section"]),
    "not_a_table": ('grid = [1, 2]', ["grid", "table"]),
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


def test_readme_example_config_is_complete_and_gives_the_defaults(tmp_path):
    block = re.search(r"<!-- example-config -->\s*```toml\n(.*?)```", README.read_text(), re.S)
    assert block, "README lost its complete example config"
    text = block.group(1)
    p = tmp_path / "example.toml"
    p.write_text(text)
    cfg, grid = load_toml(p, allow_grid=True)
    assert cfg == Config()
    g = make_grid(grid, [])
    assert g.keys == ("seed", "vehicle.turn_radius", "tracker.lookahead") and len(g.cells()) == 8
    # every key is written out, each once
    written = set()
    section = ""
    for line in text.splitlines():
        line = line.split("#")[0].strip()
        if line.startswith("["):
            section = line.strip("[]")
        elif "=" in line and not section.startswith("grid"):
            key = line.split("=")[0].strip()
            name = f"{section}.{key}" if section else key
            assert name not in written, name
            written.add(name)
    # every key written is a configuration key, and every section is there (a key added since
    # belongs in this example too: its default is checked above once it is written out)
    assert written <= known_keys(), written - known_keys()
    assert {k.split(".")[0] for k in written} >= set(SECTIONS) | {"seed", "samples", "horizon", "dt",
                                                                  "delta", "controllers"}
    # a study file without the grid, and refused with it
    with pytest.raises(ConfigError, match="sweep"):
        load_toml(p)
    p.write_text(text.split("# sweeps only")[0])
    assert load_toml(p) == Config()


# ---------------------------------------------------------------- output folders

def test_study_and_sweep_create_a_missing_output_folder(tmp_path, capsys):
    cfg = tmp_path / "small.toml"
    # SMALL as it is, and the sweep of test_study_cli's SWEEP in the nested form: the programs
    # the other studies compiled, from the cache
    cfg.write_text(SMALL)
    out = tmp_path / "new" / "deeper" / "s.h5"
    assert main(["study", str(cfg), "--out", str(out), "--no-progress"]) == 0, capsys.readouterr().err
    assert out.is_file()
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(SMALL + "\n[grid.vehicle]\nturn_radius = [1.0, 2.0]\n")
    out = tmp_path / "other" / "sw.h5"
    assert main(["sweep", str(sweep), "--out", str(out)]) == 0, capsys.readouterr().err
    with h5py.File(out) as fh:
        assert list(fh["summary"]["vehicle.turn_radius"][::3]) == [1.0, 2.0]
    err = capsys.readouterr().err
    # the bar counts sample-steps: 2 cells × 300 samples × 400 steps
    assert "240k/240k" in err and "sample-step" in err, err[-500:]


def test_a_failed_run_removes_the_folders_it_created(tmp_path, capsys, monkeypatch):
    import dubins_jax.cli.study as study_command
    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL)

    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(study_command, "run_study_into", interrupted)
    (tmp_path / "kept").mkdir()
    out = tmp_path / "kept" / "new" / "deeper" / "s.h5"
    assert main(["study", str(cfg), "--out", str(out), "--no-progress"]) != 0
    assert not (tmp_path / "kept" / "new").exists() and (tmp_path / "kept").is_dir()


def test_an_output_under_a_file_is_refused_and_the_file_left_alone(tmp_path, capsys):
    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL)
    blocker = tmp_path / "notes.txt"
    blocker.write_text("mine")
    for command in ("study", "sweep"):
        argv = [command, str(cfg), "--out", str(blocker / "sub" / "o.h5"), "--no-progress"]
        assert main(argv + (["--grid", "seed=0,1"] if command == "sweep" else [])) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "is a file, not a folder" in err[0], err
        assert blocker.read_text() == "mine"


# ---------------------------------------------------------------- progress bar

class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_bar_says_compiling_and_leaves_compilation_out_of_its_rate(monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr(progress.time, "perf_counter", clock)
    out = io.StringIO()
    bar = progress.Progress(total=4096, desc="disturbed starts", file=out, mininterval=0, unit="sample")
    try:
        progress._on_duration(progress._LOWERED, 1.0)  # a lowering ended: XLA compiles now
        assert bar.description == "disturbed starts (compiling)"
        assert "disturbed starts (compiling)" in out.getvalue()  # shown at once, not at the next update
        assert bar.format_dict["rate"] == 0.0  # shown as "?", not a rate that includes compiling
        clock.t += 39.0
        progress._on_duration(progress._COMPILED, 37.0)
        assert bar.description == "disturbed starts"
        clock.t += 1.0
        bar.update(1024)  # 40 s of wall time, of which 38 s compiling: 2 s of work
        assert bar.rate == pytest.approx(512.0)
        clock.t += 2.0
        bar.update(1024)
        assert bar.rate == pytest.approx(512.0)
        d = bar.format_dict
        assert d["rate"] == pytest.approx(512.0)
        assert (d["total"] - d["n"]) / d["rate"] == pytest.approx(4.0)  # the time left: 2,048 more at 512/s
        bar.set_description("next")
        assert bar.description == "next"
        bar.skip(1024)  # done elsewhere (another job): shown, not in the rate
        assert bar.n == 3072 and bar.rate == pytest.approx(512.0)
    finally:
        bar.close()


def test_sweep_bar_counts_sample_steps_and_ignores_planning_time(monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr(progress.time, "perf_counter", clock)
    # two cells of 100 samples: 1,000 steps, then 10 steps
    bar = progress.Progress(total=100 * 1000 + 100 * 10, desc="sweep", file=io.StringIO(), unit="sample-step")
    try:
        clock.t += 50.0  # planning every cell
        long_cell = bar.per(1000)
        long_cell.clock_from_now()
        clock.t += 10.0
        long_cell.update(100)
        assert bar.n == 100_000 and bar.rate == pytest.approx(10_000.0)
        d = bar.format_dict
        assert (d["total"] - d["n"]) / d["rate"] == pytest.approx(0.1)  # 1,000 sample-steps left, not a cell
    finally:
        bar.close()


def test_bar_sees_a_real_jax_compilation():
    import jax
    import jax.numpy as jnp
    seen = []
    bar = progress.Progress(total=1, desc="x", disable=True)
    orig = bar._show

    def spy(refresh=True):
        seen.append(bar.description)
        orig(refresh)
    bar._show = spy
    try:
        jax.jit(lambda v: jnp.cos(v) * 3.0 + 17.0)(jnp.zeros(7, jnp.float32)).block_until_ready()
    finally:
        bar.close()
    assert "x (compiling)" in seen and seen[-1] == "x", seen
