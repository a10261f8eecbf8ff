"""`dubins-jax study`: bad config files and settings refused in one line before any work,
failed plans, write faults that leave no partial file, an existing output from another
config, user controllers imported from the config's folder, and every controller seeing the
same draws."""

import errno
import json

import h5py
import numpy as np
import pytest
from helpers import listing, refused, run

import dubins_jax.planning
import dubins_jax.results
import dubins_jax.study
from dubins_jax.cli import main
from dubins_jax.config import ConfigError, from_dict, load_toml, user_controllers

BAD_FILES = {
    "malformed": ("samples = [", "malformed TOML"),
    "unknown": ("wingspan = 3", "wingspan"),
    "unknown_section_key": ("[vehicle]\nwingspan = 3", "vehicle.wingspan"),
    "wrong_type": ('samples = "many"', "samples"),
    "wrong_type_vector": ("[orbit]\ncenter = 3", "orbit.center"),
    "out_of_range": ("[vehicle]\nturn_radius = -1", "vehicle.turn_radius"),
    "kind": ('[disturbance]\nkind = "cauchy"', "disturbance.kind"),
    "grid_in_study": ('[grid]\n"vehicle.turn_radius" = [1, 2]', "grid"),
}


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_bad_config_files(tmp_path, capsys, name):
    text, field = BAD_FILES[name]
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    out = tmp_path / "out.h5"
    assert main(["study", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0], err
    assert not out.exists()


def test_existing_output_from_another_config_is_refused_unless_forced(tmp_path, cfg_file, capsys):
    out = tmp_path / "o.h5"
    with h5py.File(out, "w") as fh:
        fh.attrs["config"] = json.dumps({"samples": 1})
    before = out.read_bytes()
    assert main(["study", str(cfg_file), "--out", str(out), "--no-progress"]) == 2
    assert "different config" in capsys.readouterr().err
    assert out.read_bytes() == before
    # SMALL as it is (not fewer samples): the same programs as the other studies, from the cache
    assert main(["study", str(cfg_file), "--out", str(out), "--no-progress", "--force"]) == 0
    with h5py.File(out) as fh:
        assert fh["clf/x0"].shape == (300, 3)


@pytest.mark.parametrize("key", ["learning_rate", "penalty_start", "penalty_end", "effort_weight", "gap_tolerance"])
def test_non_finite_planner_settings_are_refused(tmp_path, quick_cfg, capsys, key):
    out = tmp_path / "o.h5"
    refused(["study", quick_cfg, "--out", out, "--set", f"planner.{key}=inf"], capsys, f"planner.{key}")
    assert not out.exists()


def test_an_allowed_failed_plan_runs_and_every_study_stores_time_convergence_and_gap(
    tmp_path, quick_cfg, capsys, stand_in
):
    stand_in.update(time=9.0, converged=False)
    out = tmp_path / "o.h5"
    code, err, stdout = run(
        [
            "study",
            quick_cfg,
            "--out",
            out,
            "--no-progress",
            "--set",
            'controllers=["clf"]',
            "--set",
            "planner.allow_unconverged=true",
        ],
        capsys,
    )
    assert code == 0, err
    assert any("warning" in e and "allow_unconverged" in e for e in err), err
    assert "plan: time to orbit 9.0000 s, exact minimum 8.6895 s, gap 3.573%" in stdout
    with h5py.File(out) as fh:
        a = fh["plan"].attrs
        assert a["time_to_orbit"] == pytest.approx(9.0) and not a["converged"]
        assert a["exact_time"] == pytest.approx(8.6895) and a["gap"] == pytest.approx(0.03573, abs=1e-5)
        assert a["gap_tolerance"] == 0.02 and a["allow_unconverged"]


@pytest.mark.parametrize(
    "setting,field",
    [
        ("samples=64.5", "samples"),
        ("tracker.window=2.5", "tracker.window"),
        ("samples=1e12", "samples"),
        ("seed=1.5", "seed"),
        ("tracker.lookahead=inf", "tracker.lookahead"),
    ],
)
def test_integer_fields_refuse_non_integral_and_huge_floats(tmp_path, quick_cfg, capsys, setting, field):
    refused(["study", quick_cfg, "--out", tmp_path / "o.h5", "--set", setting], capsys, field)
    assert listing(tmp_path) == ["small.toml"]


@pytest.mark.parametrize(
    "setting,field",
    [
        ("tracker.window=1e9", "tracker.window"),
        ("horizon=1e9", "horizon"),
        ("horizon=1e308", "horizon"),
        ("dt=1e-300", "horizon"),
    ],
)
def test_huge_sizes_are_refused_not_an_overflow_error(tmp_path, quick_cfg, capsys, setting, field):
    refused(["study", quick_cfg, "--out", tmp_path / "o.h5", "--set", setting], capsys, field)


@pytest.mark.parametrize(
    "setting", ["tracker.lookahead=1e9", "planner.iterations=1e9", "planner.n_intervals=1e9", "samples=3e9"]
)
def test_fields_have_documented_upper_bounds(tmp_path, quick_cfg, capsys, setting):
    line = refused(["study", quick_cfg, "--out", tmp_path / "o.h5", "--set", setting], capsys, setting.split("=")[0])
    assert "must be an integer in [" in line


def test_a_write_error_is_one_line_and_the_partial_file_is_removed(tmp_path, quick_cfg, capsys, monkeypatch, stand_in):
    def full_disk(fh, *args, **kwargs):
        fh.create_dataset("x", data=np.zeros(1000))
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(dubins_jax.results, "write_study", full_disk)
    out = tmp_path / "o.h5"
    refused(["study", quick_cfg, "--out", out, "--no-progress"], capsys, "No space left on device", code=1)
    assert listing(tmp_path) == ["small.toml"]


@pytest.fixture
def file_size_limit():
    """`ulimit -f` of 100 KiB for this process, for the length of one test."""
    import resource

    old = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (100 * 1024, old[1]))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, old)


def test_a_file_size_limit_gets_one_line_not_a_crash(tmp_path, quick_cfg, capsys, file_size_limit):
    # Up front: the study's estimate exceeds the limit.
    refused(
        ["study", quick_cfg, "--out", tmp_path / "o.h5", "--set", "samples=100000", "--no-progress"],
        capsys,
        "ulimit -f",
    )
    # While writing: HDF5 fails on the write and again on close; one WriteFailed, no partial.
    with pytest.raises(dubins_jax.results.WriteFailed, match="File too large; the partial file was removed"):
        with dubins_jax.results.atomic_h5(tmp_path / "big.h5") as fh:
            fh.create_dataset("x", data=np.zeros(10**6))
    assert listing(tmp_path) == ["small.toml"]


@pytest.mark.parametrize("keep", [0, 4])
def test_the_size_estimate_is_close_to_the_file_so_a_study_that_fits_the_limit_runs(
    tmp_path, quick_cfg, capsys, stand_in, keep
):
    import resource

    from dubins_jax.cli.resources import study_needs

    out = tmp_path / "o.h5"
    argv = ["study", quick_cfg, "--out", out, "--keep-trajectories", keep, "--no-progress", "--force"]
    assert run(argv, capsys)[0] == 0
    estimate, size = study_needs(load_toml(quick_cfg), keep)[0], out.stat().st_size
    assert size <= estimate <= 2 * size, (estimate, size)
    # under a file-size limit half above the file (the programs compiled above: nothing else
    # is written), the same study is not refused up front
    old = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (int(size * 1.5), old[1]))
    try:
        code, err, _ = run(argv, capsys)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, old)
    assert code == 0, err


COMPARISON = ("tvlqr", "vector_field", "pure_pursuit", "kanayama_v")


def test_the_comparison_controllers_run_in_a_study_with_the_same_draws(tmp_path):
    from dubins_jax.cli import main
    from dubins_jax.results import read_results

    out, cfg = tmp_path / "s.h5", tmp_path / "s.toml"
    # the horizon of helpers.SMALL, and the default planner, whose solve the test run
    # has cached
    cfg.write_text(
        "samples = 16\nhorizon = 20.0\n"
        'controllers = ["clf", "tvlqr", "vector_field", "pure_pursuit", "kanayama_v"]\n'
        "[vehicle]\nspeed_authority = true\n"
    )
    assert main(["study", str(cfg), "--out", str(out), "--no-progress"]) == 0
    res = read_results(out)
    starts = [np.asarray(res[c]["x0"]) for c in COMPARISON]
    for s in starts[1:]:
        np.testing.assert_array_equal(starts[0], s)


def test_toml_imports_the_controller_from_the_config_folder(project, capsys):
    folder, cfg = project
    c = load_toml(cfg)
    users = user_controllers(c)
    assert list(users) == ["heading_p"] and users["heading_p"].gains.k == 0.3
    assert c.groups == ("clf", "heading_p")
    out = folder / "o.h5"
    assert main(["study", str(cfg), "--out", str(out), "--no-progress", "--set", "gains.heading_p.k=2.0"]) == 0
    with h5py.File(out, "r") as fh:
        assert "heading_p" in fh and "clf" in fh
        assert float(np.mean(fh["heading_p"]["captured"][()])) == 1.0  # k = 2 captures, k = 0.3 does not


@pytest.mark.parametrize(
    "entry, expected",
    [
        ("no_such_module_xyz:heading_p", "no module named 'no_such_module_xyz'"),
        ("my_uc_module:missing", "has no attribute 'missing'"),
        ("my_uc_module:not_a_controller", "is a int, not a dubins_jax.Controller"),
        ("my_uc_module:vector_field", "built-in controller's name"),
    ],
)
def test_a_bad_controller_entry_is_one_line_and_exit_2(project, capsys, entry, expected):
    folder, cfg = project
    out = folder / "o.h5"
    code = main(
        [
            "study",
            str(cfg),
            "--out",
            str(out),
            "--no-progress",
            "--set",
            f'controllers=["clf", "{entry}"]',
            "--set",
            "gains={}",
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and expected in err[0] and "controllers" in err[0], err
    assert not out.exists()


def test_an_unknown_gain_is_refused(project, capsys):
    folder, cfg = project
    out = folder / "o.h5"
    assert main(["study", str(cfg), "--out", str(out), "--no-progress", "--set", "gains.heading_p.kk=1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "gains.heading_p.kk" in err[0] and "unknown gain" in err[0] and "k" in err[0]
    assert not out.exists()
    with pytest.raises(ConfigError, match="no controller 'other'"):
        from_dict({"gains": {"other": {"k": 1.0}}})


BROKEN = """
import jax.numpy as jnp
import dubins_jax as dj

def only_u(gains, obs, carry):
    return -obs.state[2]

def raises(gains, obs, carry):
    raise ValueError("my law is not written yet")

only_rate = dj.Controller(act=only_u)
unwritten = dj.Controller(act=raises)
"""


@pytest.mark.parametrize(
    "name, words",
    [
        ("only_rate", "act returned float32[]; expected (u, carry)"),
        ("unwritten", "act raised ValueError: my law is not written yet"),
    ],
)
def test_a_users_controller_that_breaks_the_contract_is_one_line_exit_2(tmp_path, capsys, name, words):
    (tmp_path / "broken_uc.py").write_text(BROKEN)
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'samples = 16\nhorizon = 5.0\ncontrollers = ["broken_uc:{name}"]\n[planner]\nmethod = "exact"\n')
    code, err, _ = run(["study", cfg, "--out", tmp_path / "o.h5", "--no-progress"], capsys)
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"dubins-jax: error: controller '{name}': ") and words in err[0], err
    assert listing(tmp_path) == ["broken_uc.py", "c.toml"]
