"""Results files describe themselves: provenance of the run, units, names and dimensions
that h5py and netCDF readers (h5netcdf, xarray) see; the README's sweep snippet gives one
controller's numbers."""

import datetime
import importlib.metadata
import platform
import re
import shutil
import subprocess
from pathlib import Path

import h5py
import jax
import numpy as np
import pytest

from dubins_jax import __version__, provenance
from dubins_jax.cli import main
from dubins_jax.config import Config
from dubins_jax.results import atomic_h5, write_provenance, write_study
from dubins_jax.study import Chunk

README = Path(__file__).resolve().parents[1] / "README.md"


def test_root_attributes_name_versions_backend_command_and_time(tmp_path, monkeypatch):
    monkeypatch.setattr(provenance, "_COMMAND_LINE", None)
    provenance.record_command_line(["dubins-jax", "study", "my config.toml", "--out", "o.h5"])
    path = tmp_path / "p.h5"
    with atomic_h5(path) as fh:
        write_provenance(fh, '{"seed": 4}', 4)
    with h5py.File(path) as fh:
        a = dict(fh.attrs)
    assert a["config"] == '{"seed": 4}' and a["seed"] == 4
    assert a["version"] == __version__
    assert a["python_version"] == platform.python_version()
    assert a["jax_version"] == jax.__version__
    assert a["jaxlib_version"] == importlib.metadata.version("jaxlib")
    assert a["numpy_version"] == np.__version__ and a["h5py_version"] == h5py.__version__
    assert a["optax_version"] == importlib.metadata.version("optax")
    assert a["backend"] == jax.default_backend() and a["device_count"] == jax.device_count()
    assert a["device_kind"] and a["process_count"] == jax.process_count() and a["prng_impl"]
    assert a["command_line"] == "dubins-jax study 'my config.toml' --out o.h5"
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", a["created_utc"])
    datetime.datetime.strptime(a["created_utc"], "%Y-%m-%dT%H:%M:%SZ")
    assert set(provenance.RUN_ATTRS) <= set(a)


def _git(folder, *args):
    return subprocess.run(
        ["git", "-C", str(folder), "-c", "user.name=t", "-c", "user.email=t@t", *args],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()


def _repo(root: Path, project: str) -> Path:
    (root / "dubins_jax").mkdir(parents=True)
    (root / "dubins_jax" / "__init__.py").write_text("")
    (root / "pyproject.toml").write_text(f'[project]\nname = "{project}"\n')
    _git(root, "init", "-q")
    _git(root, "add", ".")
    _git(root, "commit", "-q", "-m", "x")
    return root / "dubins_jax"


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_commit_is_recorded_only_for_the_packages_own_checkout(tmp_path):
    loose = tmp_path / "loose" / "dubins_jax"
    loose.mkdir(parents=True)
    assert provenance.package_commit(loose) == ("", False)  # outside any repository
    inside_other = _repo(tmp_path / "other", "someone_elses_project")
    assert provenance.package_commit(inside_other) == ("", False)  # not that repository's commit
    own = _repo(tmp_path / "own", "dubins_jax")
    head = _git(own.parent, "rev-parse", "HEAD")
    assert provenance.package_commit(own) == (head, False)
    (own / "__init__.py").write_text("# edited\n")
    assert provenance.package_commit(own) == (head, True)
    # The installed package: its own checkout's commit (editable install) or "" (a wheel).
    here = Path(provenance.__file__).parent
    top = provenance.checkout_of(here)
    expected = "" if top is None else _git(top, "rev-parse", "HEAD")
    assert provenance.package_commit()[0] == expected


S, K, H = 6, 2, 8


@pytest.fixture(scope="module")
def study_file(tmp_path_factory):
    """A study file from the package's own streaming writer, with made-up numbers."""
    rng = np.random.default_rng(1)
    names = ["clf", "mclf"]
    metrics = {
        c: {
            "t_reach": rng.uniform(5, 9, S).astype("f4"),
            "control_cost": rng.uniform(0, 2, S),
            "reached": np.ones(S, bool),
            "t_capture": rng.uniform(5, 9, S),
            "captured": np.ones(S, bool),
            "final_error": rng.uniform(0, 0.1, S),
            "lag": rng.uniform(0, 1, S),
            "finite": np.ones(S, bool),
        }
        for c in names
    }
    chunk = Chunk(
        start=0,
        n=S,
        x0=rng.normal(size=(S, 3)),
        metrics=metrics,
        states={c: rng.normal(size=(K, H + 1, 3)) for c in names},
        controls={c: rng.normal(size=(K, H)) for c in names},
    )
    plan = {
        "x0": np.zeros(3),
        "controls": np.zeros(20),
        "states": np.zeros((21, 3)),
        "knots_controls": np.zeros(3),
        "knots_durations": np.ones(3),
        "loss_history": np.zeros(7),
        "grad_norm_history": np.zeros(7),
    }
    path = tmp_path_factory.mktemp("prov") / "study.h5"
    with atomic_h5(path) as fh:
        write_study(fh, Config().to_json(), 0, plan, {"dt": 0.05}, [chunk], names, S, H, K)
    return path


def _dims(ds):
    return tuple(d.label for d in ds.dims), tuple(d[0].name.rsplit("/", 1)[-1] for d in ds.dims)


def test_study_datasets_carry_units_names_and_dimension_scales(study_file):
    with h5py.File(study_file) as fh:
        g = fh["mclf"]
        for name, units in (
            ("t_reach", "s"),
            ("control_cost", "rad2 s-1"),
            ("final_error", "m"),
            ("lag", "m"),
            ("captured", "1"),
            ("x0", "m, m, rad"),
        ):
            assert g[name].attrs["units"] == units, name
            assert g[name].attrs["long_name"], name
        assert _dims(g["t_reach"]) == (("sample",), ("sample",))
        assert _dims(g["x0"]) == (("sample", "state"), ("sample", "state"))
        np.testing.assert_array_equal(g["sample"][()], np.arange(S))
        assert [s.decode() for s in g["state"][()]] == ["x", "y", "theta"]
        t = g["trajectories"]
        assert _dims(t["states"])[0] == ("sample", "step", "state")
        assert _dims(t["controls"])[0] == ("sample", "interval")
        assert t["step"].shape == (H + 1,) and t["interval"].shape == (H,)
        assert _dims(fh["plan/states"])[0] == ("step", "state")
        assert _dims(fh["plan/loss_history"])[0] == ("iteration",)
        assert _dims(fh["plan/knots_durations"])[0] == ("knot",)


def test_xarray_sees_named_dimensions(study_file):
    xr = pytest.importorskip("xarray")
    pytest.importorskip("h5netcdf")
    with xr.open_dataset(study_file, group="mclf", engine="h5netcdf") as ds:
        assert not [d for d in ds.dims if str(d).startswith("phony_dim")]
        assert ds["x0"].dims == ("sample", "state")
        assert list(ds["state"].values) == ["x", "y", "theta"]
        assert ds["t_reach"].attrs["units"] == "s" and ds.sizes["sample"] == S
    with xr.open_dataset(study_file, group="mclf/trajectories", engine="h5netcdf") as ds:
        assert ds["states"].dims == ("sample", "step", "state")


SWEEP = """
samples = 12
horizon = 4.0
controllers = ["clf", "mclf"]
[planner]
method = "exact"
[grid]
"vehicle.turn_radius" = [1.0, 2.0]
"tracker.lookahead" = [0, 5]
"""


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory):
    """A real (tiny) sweep, run in this process."""
    d = tmp_path_factory.mktemp("sweep")
    (d / "s.toml").write_text(SWEEP)
    out = d / "s.h5"
    assert main(["sweep", str(d / "s.toml"), "--out", str(out), "--no-progress"]) == 0
    return out


def test_sweep_file_names_its_grid_and_its_command(sweep_file):
    with h5py.File(sweep_file) as fh:
        assert fh.attrs["command_line"].startswith("dubins-jax sweep ")
        table = fh["summary"][()]
        g = fh["grid"]
        rate = g["captured_rate"]
        assert tuple(d.label for d in rate.dims) == ("controller", "vehicle.turn_radius", "tracker.lookahead")
        assert [c.decode() for c in g["controller"][()]] == ["clf", "mclf"]
        np.testing.assert_array_equal(g["vehicle.turn_radius"][()], [1.0, 2.0])
        for row in table:
            ci = ["clf", "mclf"].index(row["controller"].decode())
            ri = [1.0, 2.0].index(row["vehicle.turn_radius"])
            ki = [0.0, 5.0].index(row["tracker.lookahead"])
            assert rate[ci, ri, ki] == row["captured_rate"]
        assert g["t_reach_median"].attrs["units"] == "s"
        # the cells' datasets were copied from the cell files; their scales still resolve
        x0 = fh["cells/3/mclf/x0"]
        assert _dims(x0) == (("sample", "state"), ("sample", "state"))
        assert x0.dims[0][0].name == "/cells/3/mclf/sample"


def test_xarray_reads_the_sweep_grid_and_cells(sweep_file):
    xr = pytest.importorskip("xarray")
    pytest.importorskip("h5netcdf")
    with xr.open_dataset(sweep_file, group="grid", engine="h5netcdf") as ds:
        assert ds["captured_rate"].dims == ("controller", "vehicle.turn_radius", "tracker.lookahead")
        assert ds["control_cost_median"].attrs["units"] == "rad2 s-1"
        assert (
            float(ds["captured_rate"].sel(controller="mclf").isel({"vehicle.turn_radius": 0, "tracker.lookahead": 0}))
            >= 0
        )
    with xr.open_dataset(sweep_file, group="cells/0/mclf", engine="h5netcdf") as ds:
        assert ds["x0"].dims == ("sample", "state") and ds.sizes["sample"] == 12


def _snippet(tag):
    block = re.search(rf"<!-- {tag} -->\s*```python\n(.*?)```", README.read_text(), re.S)
    assert block, f"README lost its {tag}"
    return block.group(1)


def test_readme_sweep_snippet_gives_one_controllers_table(sweep_file):
    code = _snippet("sweep-snippet").replace("runs/b_radius_lookahead.h5", str(sweep_file))
    with h5py.File(sweep_file) as fh:
        table = fh["summary"][()]
    mclf = table[table["controller"] == b"mclf"]
    expected = {(r["vehicle.turn_radius"], r["tracker.lookahead"]): r["captured_rate"] for r in mclf}
    pytest.importorskip("pandas")
    namespace = {}
    exec(compile(code, "README.md", "exec"), namespace)
    pivot = namespace["rates"]
    assert sorted(pivot.index) == [1.0, 2.0] and sorted(pivot.columns) == [0.0, 5.0]
    for (r, k), v in expected.items():
        assert pivot.loc[r, k] == v
    assert b"clf" in set(table["controller"])  # a second controller was there to be averaged in


def test_readme_xarray_snippet_gives_the_same_table(sweep_file):
    pytest.importorskip("xarray")
    pytest.importorskip("h5netcdf")
    pytest.importorskip("pandas")
    namespace = {}
    for tag in ("sweep-snippet", "sweep-xarray-snippet"):
        code = _snippet(tag).replace("runs/b_radius_lookahead.h5", str(sweep_file))
        exec(compile(code, "README.md", "exec"), namespace)
    grid_rates, rates = namespace["grid_rates"], namespace["rates"]
    assert grid_rates.dims == ("vehicle.turn_radius", "tracker.lookahead")
    np.testing.assert_array_equal(
        grid_rates.values,
        rates.loc[grid_rates["vehicle.turn_radius"].values, grid_rates["tracker.lookahead"].values].values,
    )
