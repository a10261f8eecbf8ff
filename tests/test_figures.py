"""Each figure shows what a reader takes from it: tested on a synthetic results file whose
answers are known (a zero-cost mass, unreached samples with a large whole-horizon cost, a
known pattern of captured alternates), not just that a file appears.

No simulation here: the file is written with the package's own writer from made-up arrays.
"""

import json

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

import matplotlib.pyplot as plt
from helpers import PAPER_FIGURES

from dubins_jax import figures
from dubins_jax.config import Config
from dubins_jax.results import atomic_h5, write_arrays, write_provenance
from dubins_jax.statistics import summarize
from dubins_jax.sweep import Grid, summary_table

N = 200


H = 240


DT = 0.05


NAMES = ["clf", "open_loop", "mclf", "mclf_paper"]


N_ZERO = 70  # clf samples of cost exactly 0


N_UNREACHED = 12  # open_loop samples that never reach the band; their cost is the whole horizon's


ALT_CAPTURED = {
    "clf": [1] * 10,
    "open_loop": [0] * 8 + [1, 0],
    "mclf": [1] * 10,
    "mclf_paper": [0, 1, 1, 1, 1, 1, 1, 0, 1, 1],
}


def _path_to_orbit(x0, n):
    """A straight line from x0 to the top of C, then counter-clockwise round C (R = 2)."""
    t_line = n // 4
    p0, p1 = np.array(x0[:2]), np.array([0.0, 2.0])
    s = np.linspace(0, 1, t_line)[:, None]
    line = p0 + s * (p1 - p0)
    phi = np.pi / 2 + np.linspace(0, 2 * np.pi, n + 1 - t_line)
    circ = np.stack([2 * np.cos(phi), 2 * np.sin(phi)], 1)
    pos = np.concatenate([line, circ])
    th = np.concatenate([np.full(t_line, x0[2]), phi + np.pi / 2])
    return np.column_stack([pos, th]).astype(np.float32), t_line


def _metrics(rng, name):
    t_reach = rng.uniform(6, 20, N)
    cost = rng.lognormal(-0.5, 0.5, N)
    reached = np.ones(N, bool)
    captured = rng.uniform(size=N) < {"mclf_paper": 0.6, "open_loop": 0.3}.get(name, 0.99)
    if name == "clf":
        cost[:N_ZERO] = 0.0
    if name == "open_loop":
        reached[:N_UNREACHED] = False
        t_reach[:N_UNREACHED] = np.nan
        cost[:N_UNREACHED] = 208.0
        captured[:N_UNREACHED] = False
    return {
        "t_reach": t_reach,
        "control_cost": cost,
        "reached": reached,
        "t_capture": np.where(captured, t_reach + 1, np.nan),
        "captured": captured,
        "final_error": np.where(captured, rng.lognormal(-4, 1, N), rng.uniform(0.6, 3, N)),
        "lag": rng.uniform(0, 1, N),
        "finite": np.ones(N, bool),
    }


@pytest.fixture(scope="module")
def paper_file(tmp_path_factory):
    rng = np.random.default_rng(0)
    cfg = Config()
    path = tmp_path_factory.mktemp("fig") / "paper.h5"
    x0 = np.array(cfg.start.nominal, np.float32)
    states, join = _path_to_orbit(x0, H + 60)
    with atomic_h5(path) as fh:
        write_provenance(fh, cfg.to_json(), 0)
        write_arrays(
            fh.create_group("plan"),
            {
                "x0": x0,
                "states": states,
                "controls": np.where(np.arange(H + 60) < join, 0.0, 0.5),
                "knots_controls": np.array([0.5, 0.0, -0.5]),
                "knots_durations": np.array([0.6, 6.0, 2.1]),
                "loss_history": np.zeros(5),
                "grad_norm_history": np.zeros(5),
            },
            {
                "dt": DT,
                "time_to_orbit": join * DT,
                "join_index": join,
                "converged": True,
                "final_loss": 1.0,
                "direction": np.array([1.0, 0.0, -1.0]),
                "word": "LSR",
                "method": "shooting",
            },
        )
        for c in NAMES:
            m = _metrics(rng, c)
            x0s = x0 + rng.normal(size=(N, 3)) * [1, 1, 0.2]
            write_arrays(fh.create_group(c), {"x0": x0s, **m}, summarize(m))
            nom = {"states": states[: H + 1], "controls": np.full(H, 0.3), "t_reach": 12.6}
            write_arrays(fh.create_group(f"nominal/{c}"), nom)
            cap = np.array(ALT_CAPTURED[c], bool)
            alt_states = np.stack([states[: H + 1] + [0.1 * i, 0.0, 0.0] for i in range(10)])
            write_arrays(
                fh.create_group(f"alternates/{c}"),
                {
                    "x0": alt_states[:, 0],
                    "states": alt_states,
                    "controls": np.zeros((10, H)),
                    "captured": cap,
                    "final_error": np.where(cap, 0.01, 1.5),
                },
            )
    return path


@pytest.fixture(scope="module")
def paper_figs(paper_file):
    from dubins_jax.results import read_results

    res = read_results(paper_file)
    figs = figures.build_paper_figures(res)
    yield res, figs
    for f in figs.values():
        plt.close(f)


def _texts(fig):
    return [t.get_text() for t in fig.findobj(matplotlib.text.Text)]


def _legend(ax):
    return [t.get_text() for t in ax.get_legend().get_texts()]


def test_every_paper_figure_is_built(paper_figs):
    _, figs = paper_figs
    assert list(figs) == list(PAPER_FIGURES)


@pytest.mark.parametrize(
    "stem",
    [
        "fig02_clf_trajectory",
        "fig04_optimal_trajectory",
        "fig06_disturbed_suboptimal",
        "fig07_mclf_disturbed",
        "fig08_open_loop_disturbed",
    ],
)
def test_position_figures_have_units_and_show_all_their_paths(paper_figs, stem):
    _, figs = paper_figs
    ax = figs[stem].axes[0]
    assert ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "y (m)"
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    for line in ax.get_lines():
        x, y = line.get_xdata(), line.get_ydata()
        assert x0 <= np.min(x) and np.max(x) <= x1 and y0 <= np.min(y) and np.max(y) <= y1, line.get_label()


def test_fig02_and_fig03_give_the_nominal_clf_run(paper_figs):
    _, figs = paper_figs
    assert "t_reach = 12.60 s" in figs["fig02_clf_trajectory"].axes[0].get_title()
    ax = figs["fig03_clf_control"].axes[0]
    assert ax.get_xlabel() == "t (s)" and ax.get_ylabel() == "u (rad/s)"
    lo, hi = ax.get_ylim()
    assert lo <= -0.5 and hi >= 0.5  # ±u_max in view


def test_fig04_draws_the_continuation_on_c_above_the_dashed_circle(paper_figs):
    res, figs = paper_figs
    ax = figs["fig04_optimal_trajectory"].axes[0]
    lines = {line.get_label(): line for line in ax.get_lines()}
    circle, then = lines["C"], lines["then on C (one lap)"]
    assert then.get_zorder() > circle.get_zorder()
    assert then.get_linewidth() > circle.get_linewidth()
    assert matplotlib.colors.to_hex(then.get_color()) != matplotlib.colors.to_hex(circle.get_color())
    j = int(res["plan"]["attrs"]["join_index"])
    assert then.get_xdata()[0] == pytest.approx(res["plan"]["states"][j, 0])


def test_fig05_has_no_spikes_to_zero(paper_figs):
    _, figs = paper_figs
    ax = figs["fig05_optimal_control"].axes[0]
    (stairs,) = [p for p in ax.patches if isinstance(p, matplotlib.patches.StepPatch)]
    assert stairs.get_data().baseline is None  # no vertical edges down to u = 0 at either end
    verts = stairs.get_path().vertices
    at_start = verts[np.isclose(verts[:, 0], 0.0), 1]
    assert set(np.round(at_start, 6)) == {0.5}  # the first knot's rate only, no drop to 0
    lo, hi = ax.get_ylim()
    assert lo < -0.5 and hi > 0.5


def test_fig06_names_its_start_and_each_outcome(paper_figs):
    res, figs = paper_figs
    ax = figs["fig06_disturbed_suboptimal"].axes[0]
    assert "alternate start 1 of 10" in ax.get_title()
    labels = _legend(ax)
    x0 = res["alternates"]["clf"]["x0"][0]
    assert any(f"({x0[0]:.2f}, {x0[1]:.2f}, {x0[2]:.2f})" in t for t in labels)
    for c in NAMES:
        outcome = "captured" if ALT_CAPTURED[c][0] else "not captured"
        assert any(t.startswith(f"{c}: {outcome}") for t in labels), (c, labels)


@pytest.mark.parametrize("stem,name", [("fig07_mclf_disturbed", "mclf"), ("fig08_open_loop_disturbed", "open_loop")])
def test_fig07_fig08_count_and_mark_the_captured_runs(paper_figs, stem, name):
    _, figs = paper_figs
    ax = figs[stem].axes[0]
    k = sum(ALT_CAPTURED[name])
    assert f"({k}/10 captured)" in ax.get_title()
    labels = _legend(ax)
    assert f"captured ({k})" in labels
    assert (f"not captured ({10 - k})" in labels) == (k < 10)
    runs = [line for line in ax.get_lines() if line.get_color() == figures.COLORS[name] and len(line.get_xdata()) > 2]
    styles = sorted(line.get_linestyle() for line in runs)
    assert styles.count("-") == k and styles.count(":") == 10 - k


def test_fig09_shows_reached_costs_only_and_says_how_many_are_left_out(paper_figs):
    res, figs = paper_figs
    fig = figs["fig09_control_cost"]
    ax = fig.axes[0]
    ticks = [t.get_text() for t in ax.get_xticklabels()]
    assert ticks[NAMES.index("open_loop")] == f"open_loop\n{N - N_UNREACHED} shown\n{N_UNREACHED} unreached left out"
    assert ticks[NAMES.index("clf")].endswith("\n0 unreached left out")
    reached_max = max(np.max(res[c]["control_cost"][res[c]["reached"]]) for c in NAMES)
    lo, hi = ax.get_ylim()
    assert hi >= reached_max and hi < 208.0  # the unreached whole-horizon cost is not drawn
    assert lo <= 0.0
    assert any("Reached samples only" in t for t in _texts(fig))


def test_fig10_shows_reached_times_in_range(paper_figs):
    res, figs = paper_figs
    ax = figs["fig10_time_cost"].axes[0]
    t = np.concatenate([res[c]["t_reach"][res[c]["reached"]] for c in NAMES])
    lo, hi = ax.get_ylim()
    assert lo <= t.min() and t.max() <= hi
    assert f"{N_UNREACHED} unreached left out" in ax.get_xticklabels()[NAMES.index("open_loop")].get_text()


def _curve(ax, name):
    (line,) = [ln for ln in ax.get_lines() if ln.get_label() == name or ln.get_label().startswith(name + " (")]
    return line


def test_fig11_counts_every_sample_so_the_gap_below_one_is_never_reached(paper_figs):
    _, figs = paper_figs
    ax = figs["fig11_time_cost_ecdf"].axes[0]
    line = _curve(ax, "open_loop")
    assert line.get_ydata()[-1] == pytest.approx((N - N_UNREACHED) / N)
    assert f"{N_UNREACHED / N:.1%} never reached" in line.get_label()
    assert _curve(ax, "mclf").get_ydata()[-1] == pytest.approx(1.0)
    assert ax.get_ylabel() == f"fraction of all {N} samples"


def test_fig12_shows_the_zero_cost_mass(paper_figs):
    _, figs = paper_figs
    fig = figs["fig12_control_cost_ecdf"]
    ax = fig.axes[0]
    assert ax.get_xscale() != "log"  # a log axis cannot show cost 0
    assert ax.get_xlim()[0] <= 0.0
    line = _curve(ax, "clf")
    x, y = line.get_xdata(), line.get_ydata()
    assert x[0] == 0.0 and y[0] == 0.0
    assert y[x == 0.0].max() == pytest.approx(N_ZERO / N)  # the jump at 0 is the zero-cost mass
    assert f"{N_ZERO / N:.1%} exactly 0" in line.get_label()
    # unreached samples are the gap below 1, not whole-horizon costs on the curve
    ol = _curve(ax, "open_loop")
    assert ol.get_xdata().max() < 208.0 and ol.get_ydata()[-1] == pytest.approx((N - N_UNREACHED) / N)
    assert all("never reached: gap below 1" not in t for t in _texts(fig))
    assert any("jump at 0" in t for t in _texts(fig))


def test_success_rates_label_the_bars_and_keep_the_legend_off_them(paper_figs):
    res, figs = paper_figs
    fig = figs["success_rates"]
    ax = fig.axes[0]
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    legend = ax.get_legend().get_window_extent(renderer)
    bars = [p for p in ax.patches if isinstance(p, matplotlib.patches.Rectangle) and p.get_height() > 0]
    assert len(bars) == 2 * len(NAMES)
    for bar in bars:
        assert not legend.overlaps(bar.get_window_extent(renderer))
    labels = [t.get_text() for t in ax.texts]
    for c in NAMES:
        assert f"{res[c]['attrs']['reached_rate']:.1%}" in labels
        assert f"{res[c]['attrs']['captured_rate']:.1%}" in labels


def test_study_figures_trajectories_are_small_multiples(paper_file, tmp_path):
    from dubins_jax.results import read_results

    res = read_results(paper_file)
    for i, c in enumerate(NAMES[:3]):  # stored trajectories for three of the four controllers
        res[c]["trajectories"] = {"attrs": {}, "states": res["alternates"][c]["states"][: 4 + i]}
    figs = figures.build_study_figures(res)
    try:
        assert {
            "distribution_t_reach",
            "distribution_control_cost",
            "distribution_final_error",
            "ecdf_t_reach",
            "ecdf_control_cost",
            "ecdf_final_error",
            "success_rates",
            "trajectories",
        } == set(figs)
        panels = [ax for ax in figs["trajectories"].axes if ax.get_visible()]
        assert [ax.get_title() for ax in panels] == NAMES[:3]
        for i, (ax, c) in enumerate(zip(panels, NAMES[:3])):
            mine = [ln for ln in ax.get_lines() if ln.get_color() == figures.COLORS[c]]
            assert len(mine) == 4 + i
            assert 0 < mine[0].get_alpha() < 1
            assert ax.get_xlabel() in ("x (m)", "") and ax.get_ylabel() in ("y (m)", "")
        ecdf = figs["ecdf_final_error"].axes[0]
        for c in NAMES:  # every sample has a final error: each curve ends at 1
            assert _curve(ecdf, c).get_ydata()[-1] == pytest.approx(1.0)
    finally:
        for f in figs.values():
            plt.close(f)


def test_sweep_heat_maps_share_one_colour_scale_and_write_each_value(synthetic_sweep_file):
    path, scale = synthetic_sweep_file
    figs = figures.build_sweep_figures(path)
    try:
        fig = figs["sweep_control_cost_median"]
        images = [im for ax in fig.axes for im in ax.get_images()]
        assert len(images) == 3
        assert len({im.get_clim() for im in images}) == 1
        assert images[0].get_clim() == pytest.approx((0.0, 5.0))
        colorbars = [ax for ax in fig.axes if ax.get_label() == "<colorbar>"]
        assert len(colorbars) == 1
        panels = [ax for ax in fig.axes if ax.get_images()]
        for ax, (c, s) in zip(panels, scale.items()):
            # clf has no lookahead: its panel says so; the trackers read tracker.lookahead
            assert ax.get_title() == (c + "\n(does not depend on tracker.lookahead)" if c == "clf" else c)
            values = sorted(float(t.get_text()) for t in ax.texts)
            np.testing.assert_allclose(values, [s * (i + 1) / 6 for i in range(6)], rtol=5e-3)
        rates = figs["sweep_captured_rate"]
        assert {im.get_clim() for ax in rates.axes for im in ax.get_images()} == {(0.0, 1.0)}
        assert sorted(t.get_text() for t in rates.axes[0].texts)[0] == "50.0%"
    finally:
        for f in figs.values():
            plt.close(f)


def test_config_order_of_controllers_is_kept(paper_figs):
    res, figs = paper_figs
    assert json.loads(res["attrs"]["config"])["controllers"] == NAMES
    ticks = [t.get_text().split("\n")[0] for t in figs["fig09_control_cost"].axes[0].get_xticklabels()]
    assert ticks == NAMES


def test_sweep_lines_against_a_radius_for_an_on_off_key(tmp_path):
    import h5py

    grid = Grid(keys=("vehicle.turn_radius", "vehicle.speed_authority"), values=((0.5, 1.0, 2.0), (False, True)))
    summaries = [
        {
            c: {
                "captured_rate": 0.9 - 0.1 * i,
                "final_error_median": 1e-4 * (i + 1),
                "lag_median": 0.05 * (i + 1),
                "control_cost_median": 1.0,
            }
            for c in ("mclf", "kanayama_v")
        }
        for i, _ in enumerate(grid.cells())
    ]
    path = tmp_path / "lines.h5"
    with h5py.File(path, "w") as fh:
        fh.attrs["config"] = Config().to_json()
        fh.attrs["grid"] = grid.to_json()
        fh.create_dataset("summary", data=summary_table(grid, summaries))
    figs = figures.build_sweep_figures(path)
    try:
        fig = figs["sweep_lines_turn_radius_speed_authority"]
        rate, err, lag = fig.axes
        assert rate.get_ylim() == (0, 1.05)
        assert err.get_yscale() == "symlog" and lag.get_yscale() == "symlog"
        assert "(m)" in err.get_title() and "(m)" in lag.get_title()
        assert [t.get_text() for t in rate.get_legend().get_texts()] == ["mclf", "kanayama_v"]
        solid = [ln for ln in rate.get_lines() if ln.get_linestyle() == "-"]
        dashed = [ln for ln in rate.get_lines() if ln.get_linestyle() == "--"]
        assert len(solid) == len(dashed) == 2  # speed authority off and on, per controller
        lo, hi = err.get_ylim()
        assert lo <= 1e-4 and 6e-4 <= hi
    finally:
        for f in figs.values():
            plt.close(f)


def test_one_key_sweep_lines_sit_at_the_key_values(tmp_path):
    import h5py

    grid = Grid(keys=("disturbance.scale",), values=((0.0, 0.25, 0.5, 1.0, 3.0),))
    summaries = [{"clf": {"captured_rate": 1.0 - 0.1 * i, "control_cost_median": 0.5}} for i in range(5)]
    path = tmp_path / "one.h5"
    with h5py.File(path, "w") as fh:
        fh.attrs["config"] = Config().to_json()
        fh.attrs["grid"] = grid.to_json()
        fh.create_dataset("summary", data=summary_table(grid, summaries))
    figs = figures.build_sweep_figures(path)
    try:
        (line,) = figs["sweep_captured_rate"].axes[0].get_lines()
        np.testing.assert_array_equal(line.get_xdata(), [0.0, 0.25, 0.5, 1.0, 3.0])  # not evenly spaced
        assert figs["sweep_control_cost_median"].axes[0].get_ylim()[0] == 0
    finally:
        for f in figs.values():
            plt.close(f)


# ---------------------------------------------------------------- tune


def _tune_file(path, objective="capture", label="captured rate", diffs=True):
    """A `tune` file whose smooth objective (about 5–6) is no rate and whose validated captured
    rates overlap while their paired difference does not include 0."""
    import h5py

    steps = np.arange(1, 41)
    rng = np.random.default_rng(1)
    with h5py.File(path, "w") as fh:
        fh.attrs.update(kind="tune", label=label, objective=objective)
        fh.attrs["validated"] = json.dumps(
            {
                m: {
                    "value": v,
                    "lo": v - 0.012,
                    "hi": v + 0.011,
                    "n": 2048,
                    "method": "wilson",
                    "higher_is_better": True,
                }
                for m, v in (("default", 0.930), ("tuned", 0.9385), ("random_search", 0.934))
            }
        )
        if diffs is not None:
            fh.attrs["paired_differences"] = json.dumps(
                {
                    "tuned - default": {"value": 0.0085, "lo": 0.0015, "hi": 0.0155},
                    "tuned - random_search": {"value": 0.0045, "lo": -0.0020, "hi": 0.0110},
                }
                if diffs
                else {}
            )
        fh["gradient/rollouts"] = 128 * steps
        fh["gradient/smooth"] = 6.0 - steps / 40
        fh["gradient/exact"] = np.clip(0.12 - 0.002 * steps + rng.normal(0, 0.01, steps.size), 0, 1)
        fh["gradient/exact"][3] = 0.0  # a batch with no miss
        fh["random_search/rollouts"] = 128 * steps
        fh["random_search/exact"] = rng.uniform(0.05, 0.4, steps.size)
        fh["random_search/best_so_far"] = np.minimum.accumulate(fh["random_search/exact"][()])
    return path


def test_tune_figure_labels_the_smooth_objective_apart_from_the_miss_rate(tmp_path):
    fig = figures.build_tune_figure(_tune_file(tmp_path / "t.h5"))
    try:
        search, smooth = [a for a in fig.axes if a.get_title() in ("search (training draws)", "")]
        assert search.get_ylabel() == "miss rate 1 − captured" and search.get_yscale() == "linear"
        assert search.get_ylim()[0] == 0.0 and search.get_ylim()[1] <= 1.02  # a rate's range, no log axis
        (line,) = [ln for ln in smooth.get_lines() if ln.get_gid() == "smooth"]
        assert line.get_ydata().max() > 5  # drawn on its own axis, whose label says what it is
        assert "smooth objective" in smooth.get_ylabel() and "rate" not in smooth.get_ylabel().split("(")[0]
        assert not any(ln.get_gid() == "smooth" for ln in search.get_lines())
        assert "gradient: smooth objective (right axis)" in _legend(search)
    finally:
        plt.close(fig)


def test_tune_figure_draws_the_paired_difference_with_its_interval(tmp_path):
    fig = figures.build_tune_figure(_tune_file(tmp_path / "t.h5"))
    try:
        (paired,) = [a for a in fig.axes if a.get_title() == "paired difference (same draws)"]
        texts = [t.get_text() for t in paired.texts]
        assert "+0.0085\n[+0.0015, +0.0155]\nexcludes 0" in texts
        assert "+0.0045\n[-0.0020, +0.0110]\nincludes 0" in texts
        assert "tuned captures more" in paired.get_ylabel()
        lo, hi = paired.get_ylim()
        assert lo < 0 < 0.0155 < hi  # the zero line and the whole interval in view
    finally:
        plt.close(fig)


@pytest.mark.parametrize("diffs", [None, False], ids=["attribute absent", "empty"])
def test_tune_figure_of_a_file_without_paired_differences_still_draws(tmp_path, diffs):
    fig = figures.build_tune_figure(_tune_file(tmp_path / "t.h5", diffs=diffs))
    try:
        assert [a.get_title() for a in fig.axes if a.get_title()] == [
            "search (training draws)",
            "validation (2048 held-out samples)",
        ]
        assert any("stores no paired differences" in t for t in _texts(fig))
    finally:
        plt.close(fig)


def test_tune_figure_of_a_cost_objective_keeps_one_axis(tmp_path):
    fig = figures.build_tune_figure(_tune_file(tmp_path / "t.h5", objective="cost", label="mean cost (s)"))
    try:
        (search,) = [a for a in fig.axes if a.get_title() == "search (training draws)"]
        assert len(fig.axes) == 3 and "mean cost (s)" in search.get_ylabel()
        assert any(ln.get_gid() == "smooth" for ln in search.get_lines())
    finally:
        plt.close(fig)


# ---------------------------------------------------------------- sweep: cost to reach


def _cost_sweep_file(path, grid):
    """A sweep where `open_loop` rarely reaches the band at the first value of the first key
    (7%) and so shows the smallest median cost there, and `heading_p` is a user controller
    whose gain `gains.heading_p.k` is swept."""
    import h5py

    summaries = []
    for cell in grid.cells():
        first = cell[grid.keys[0]] == grid.values[0][0]
        summaries.append(
            {
                c: {
                    "captured_rate": 0.07 if (c == "open_loop" and first) else 0.9,
                    "reached_rate": 0.07 if (c == "open_loop" and first) else 0.95,
                    "control_cost_median": 0.1 if (c == "open_loop" and first) else 2.0,
                }
                for c in ("open_loop", "heading_p")
            }
        )
    with h5py.File(path, "w") as fh:
        fh.attrs["config"] = Config().to_json()
        fh.attrs["grid"] = grid.to_json()
        fh.create_dataset("summary", data=summary_table(grid, summaries))
    return path


def test_sweep_cost_map_says_cost_to_reach_and_hatches_the_cells_that_rarely_reach(tmp_path):
    grid = Grid(keys=("vehicle.turn_radius", "gains.heading_p.k"), values=((0.5, 1.0), (0.5, 1.0, 2.0)))
    figs = figures.build_sweep_figures(_cost_sweep_file(tmp_path / "s.h5", grid))
    try:
        fig = figs["sweep_control_cost_median"]
        assert "median control cost to reach" in fig._suptitle.get_text()
        open_loop, heading_p = [ax for ax in fig.axes if ax.get_images()]
        hatched = [p for p in open_loop.patches if p.get_gid() == "few_reached"]
        assert len(hatched) == 3  # radius 0.5, every k: reached 7%
        assert {p.get_x() for p in hatched} == {-0.5} and all(p.get_hatch() for p in hatched)
        assert not [p for p in heading_p.patches if p.get_gid() == "few_reached"]
        (legend,) = fig.legends
        assert "fewer than 50% of the samples reached" in legend.get_texts()[0].get_text()
        assert open_loop.get_title() == "open_loop\n(does not depend on gains.heading_p.k)"
        assert heading_p.get_title() == "heading_p"
        rates = figs["sweep_captured_rate"]
        assert not [p for ax in rates.axes for p in ax.patches if p.get_gid() == "few_reached"]
        assert not rates.legends
    finally:
        for f in figs.values():
            plt.close(f)


def test_one_key_sweep_rings_the_points_that_rarely_reach_and_names_what_does_not_depend_on_it(tmp_path):
    grid = Grid(keys=("gains.heading_p.k",), values=((0.5, 1.0, 2.0),))
    figs = figures.build_sweep_figures(_cost_sweep_file(tmp_path / "s.h5", grid))
    try:
        ax = figs["sweep_control_cost_median"].axes[0]
        (ring,) = [ln for ln in ax.get_lines() if ln.get_gid() == "few_reached" and len(ln.get_xdata())]
        np.testing.assert_array_equal(ring.get_xdata(), [0.5])
        labels = _legend(ax)
        assert labels == ["open_loop (does not depend on gains.heading_p.k)", "heading_p"]
        (note,) = figs["sweep_control_cost_median"].legends
        assert note.get_texts()[0].get_text().startswith("ringed: fewer than 50% of the samples reached")
    finally:
        for f in figs.values():
            plt.close(f)


@pytest.mark.parametrize(
    "controller,key,free",
    [
        ("clf", "gains.heading_p.k", True),
        ("heading_p", "gains.heading_p.k", False),
        ("clf", "clf.a", False),
        ("mclf", "clf.a", True),
        ("kanayama_v", "tracker.k_y", False),
        ("clf", "tracker.lookahead", True),
        ("clf", "vehicle.turn_radius", False),
        ("heading_p", "tracker.window", False),
    ],
)
def test_which_controllers_a_swept_key_is_a_gain_of(controller, key, free):
    assert figures._not_a_gain_of(controller, key) is free


# ---------------------------------------------------------------- study: what disturbs the samples


def _with_config(res, **disturbance):
    cfg = json.loads(res["attrs"]["config"])
    cfg["disturbance"] = {**cfg["disturbance"], **disturbance}
    return {**res, "attrs": {**res["attrs"], "config": json.dumps(cfg)}}


def test_distribution_and_ecdf_titles_name_the_disturbances_that_are_on(paper_file):
    from dubins_jax.results import read_results

    res = _with_config(
        read_results(paper_file),
        wind={"mean": [0.3, 0.0], "sigma": [0.0, 0.0], "gust_sigma": [0.2, 0.2], "gust_tau": 1.0},
        actuator_delay=2,
        measurement_sigma=[0.05, 0.05, 0.0],
    )
    figs = figures.build_study_figures(res)
    try:
        for stem in ("distribution_t_reach", "ecdf_control_cost", "ecdf_final_error", "success_rates"):
            title = figs[stem].axes[0].get_title()
            assert "disturbed starts" not in title, (stem, title)
            assert (
                f"{N} samples, disturbed by start offsets, sensor noise, constant wind, wind gusts, "
                "actuator delay 2 steps" in title
            ), (stem, title)
    finally:
        for f in figs.values():
            plt.close(f)
    quiet = _with_config(read_results(paper_file), start_sigma=[0.0, 0.0, 0.0], wind={"mean": [0.4, 0.0]}, scale=0.0)
    assert figures._samples_text(quiet, N) == f"{N} samples, disturbed by constant wind"  # scale 0: σ's off
    assert figures._samples_text(_with_config(quiet, wind={}), N) == f"{N} samples, undisturbed"


def test_the_paper_case_keeps_disturbed_starts(paper_figs):
    _, figs = paper_figs
    assert figs["fig09_control_cost"].axes[0].get_title().endswith(f"reached samples of\n{N} disturbed starts")


def test_final_error_axes_draw_the_capture_threshold(paper_file):
    from dubins_jax.results import read_results

    res = read_results(paper_file)
    delta = json.loads(res["attrs"]["config"])["delta"]
    figs = figures.build_study_figures(res)
    try:
        violin = figs["distribution_final_error"].axes[0]
        (line,) = [ln for ln in violin.get_lines() if ln.get_gid() == "delta"]
        assert line.get_ydata()[0] == pytest.approx(np.log10(delta))  # the axis is log10 of the error
        assert f"δ = {delta:g} m: captured at or below" in _legend(violin)
        ecdf = figs["ecdf_final_error"].axes[0]
        (line,) = [ln for ln in ecdf.get_lines() if ln.get_gid() == "delta"]
        assert line.get_xdata()[0] == pytest.approx(delta)
        assert f"δ = {delta:g} m: captured at or below" in _legend(ecdf)
        assert not [ln for ln in figs["ecdf_t_reach"].axes[0].get_lines() if ln.get_gid() == "delta"]
    finally:
        for f in figs.values():
            plt.close(f)


@pytest.mark.parametrize("fmt", ["png", "pdf", "svg"])
def test_a_figure_cut_short_by_a_file_size_limit_leaves_nothing(tmp_path, fmt):
    """`ulimit -f` stops matplotlib mid-write: the error reaches the caller, and neither the
    figure nor its hidden partial file is left (matplotlib leaves a PDF or SVG cut short)."""
    import resource

    from dubins_jax.plotting import save_figure

    fig, ax = plt.subplots()
    ax.plot(np.random.default_rng(0).random(5000))  # noise: well over 4 KiB in any format
    old = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (4096, old[1]))
    try:
        with pytest.raises(OSError):
            save_figure(fig, tmp_path, "noise", fmt)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, old)
    assert list(tmp_path.iterdir()) == []
