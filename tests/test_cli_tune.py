"""`dubins-jax tune`: bad flags exit 2 and write nothing; end to end, the file and the figure,
and no overwriting."""

import json

import numpy as np
import pytest


def test_bad_flags_exit_2_and_write_nothing(tmp_path, capsys):
    from dubins_jax.cli import main

    cfg = tmp_path / "c.toml"
    cfg.write_text("samples = 64\n")
    out = tmp_path / "t.h5"
    for flags, fragment in (
        (["--params", "tracker.lookahead", "--controller", "mclf"], "--params"),
        (["--params", "clf.a", "--controller", "clf", "--alpha", "1.5"], "--alpha = '1.5'"),
        (["--params", "clf.a", "--controller", "clf", "--budget", "3"], "--budget = 3"),
        (["--params", "clf.a", "--controller", "clf", "--set", "clf.a=0.7"], "clf.a = 0.7"),
        (["--params", "clf.a", "--controller", "nope"], "--controller = 'nope'"),
        (["--params", "clf.a", "--controller", "clf", "--method", "sgd"], "--method"),
    ):
        try:
            status = main(["tune", str(cfg), *flags, "--out", str(out), "--no-cache"])
        except SystemExit as exit_:  # argparse's own choices (one line: cli._Parser)
            status = exit_.code
        assert status == 2
        err = capsys.readouterr().err.strip()
        assert fragment in err and len(err.splitlines()) == 1
        assert not out.exists() and list(tmp_path.iterdir()) == [cfg]


@pytest.mark.slow
def test_tune_end_to_end_writes_the_file_and_the_figure_and_refuses_to_overwrite(tmp_path, capsys):
    from dubins_jax.cli import main

    cfg = tmp_path / "c.toml"
    cfg.write_text("samples = 256\nhorizon = 30.0\n")
    out = tmp_path / "new" / "deeper" / "t.h5"  # missing folders are created, as study and sweep do
    argv = [
        "tune",
        str(cfg),
        "--controller",
        "clf",
        "--params",
        "clf.a,clf.eps",
        "--budget",
        "512",
        "--batch",
        "128",
        "--warm-start",
        "1",
        "--out",
        str(out),
        "--json",
        "--no-cache",
    ]
    assert main(argv) == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res) >= {"params", "default", "validated", "rollouts"}
    assert set(res["validated"]) == {"tuned", "default", "random_search"} and res["rollouts"] == 512
    assert out.exists() and out.with_name("t_objective.png").exists()
    import h5py

    with h5py.File(out, "r") as fh:
        # the warm start's 128 rollouts, then 3 steps of 128; random search 4 points of 128
        assert fh["gradient/values"].shape == (4, 2) and fh["random_search/values"].shape == (4, 2)
        assert list(fh["gradient/rollouts"][()]) == [256, 384, 512]
        # the warm start is random search's first point
        np.testing.assert_allclose(fh["gradient/values"][0], fh["random_search/values"][0], rtol=1e-5)
        assert fh["validation/tuned/captured"].shape == (256,)
    before = out.stat().st_mtime_ns
    assert main(argv) == 2 and out.stat().st_mtime_ns == before
