"""The falsify and failure figures say what they leave out: drawn from a synthetic results
file (no simulation), each checked for what a reader takes from it."""

import json

import h5py
import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

import matplotlib.pyplot as plt

from dubins_jax.config import Config
from dubins_jax.rare_events.figures import build_rare_figures

D = 600  # start offsets, per-sample and per-step noise: far more than the two drawn
L, N = 3, 200


def _rare_file(path, with_samples=True):
    rng = np.random.default_rng(0)
    cfg = Config()
    phi = np.linspace(0, 2 * np.pi, 101)
    circle = np.stack([2 * np.cos(phi), 2 * np.sin(phi), phi], 1)
    with h5py.File(path, "w") as fh:
        fh.attrs.update(config=cfg.to_json(), spec="final_error", controller="clf", kind="failure")
        f = fh.create_group("falsify")
        f["states"], f["nominal_states"] = circle * 1.3, circle
        f["history_norm"] = np.abs(rng.normal(3, 0.5, (20, 4)))
        f["history_g"] = rng.normal(0, 1, (20, 4))
        f.attrs.update(
            beta=3.1, form_p=1e-3, verified=True, t_reach=9.0, final_error=0.8, rollouts=4000.0, mc_min_norm=np.inf
        )
        g = fh.create_group("failure")
        g["level_g"] = rng.normal(1, 1, (L + 1, N))
        g["level_z3"] = rng.normal(0, 1, (L + 1, N, 3))
        g["thresholds"] = np.array([1.0, 0.4, 0.0])
        g["acceptance"] = np.array([0.5, 0.4, 0.3])
        if with_samples:
            g["samples"] = rng.normal(0, 1, (50, D)).astype(np.float32)
        g.attrs.update(
            method="subset", p0=0.1, n_per_level=N, p=1e-3, ci=[5e-4, 2e-3], cov=0.3, cov_upper=0.5, rollouts=800.0
        )
    return path


@pytest.fixture
def figs(tmp_path):
    figs = build_rare_figures(_rare_file(tmp_path / "r.h5"))
    yield figs
    for f in figs.values():
        plt.close(f)


def test_subset_levels_says_how_many_dimensions_the_plane_leaves_out(figs):
    ax = figs["subset_levels"].axes[0]
    assert ax.get_title().endswith(f"\nz₁, z₂ shown; {D - 2} more dimensions not shown")
    assert ax.get_xlabel().startswith("z₁") and ax.get_ylabel().startswith("z₂")


def test_subset_levels_of_a_file_without_its_samples_still_draws(tmp_path):
    figs = build_rare_figures(_rare_file(tmp_path / "r.h5", with_samples=False))
    try:
        assert "not shown" not in figs["subset_levels"].axes[0].get_title()
    finally:
        for f in figs.values():
            plt.close(f)


def test_most_likely_failure_names_the_capture_band_edges_in_its_legend(figs):
    ax = figs["most_likely_failure"].axes[0]
    edges = [ln for ln in ax.get_lines() if ln.get_gid() == "band_edge"]
    assert len(edges) == 2
    cfg = json.loads(Config().to_json())
    delta, radius, (cx, cy) = cfg["delta"], cfg["orbit"]["radius"], cfg["orbit"]["center"]
    radii = sorted(float(np.hypot(ln.get_xdata()[0] - cx, ln.get_ydata()[0] - cy)) for ln in edges)
    assert radii == pytest.approx([radius - delta, radius + delta])
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert f"capture band edges, R ± δ (δ = {delta:g} m)" in labels


def test_a_trusted_answer_is_labelled_trusted_with_its_own_note_not_a_stage_reason(tmp_path):
    """An auto file whose answer is trusted though one stage is not: the answer's row says
    "trusted" and its first note of its own, and the stage's reason stays on the stage's row."""
    path = tmp_path / "auto.h5"
    stage_reason = "screen not trusted: only 3.6 effective weighted failures (need 20)"
    note = "subset (6.0e-06) lies below 8.4e-06: its runs missed a region the mixture covers"
    with h5py.File(path, "w") as fh:
        fh.attrs.update(config=Config().to_json(), spec="final_error>1.85", controller="mclf", kind="failure")
        f = fh.create_group("failure")
        f.attrs.update(method="auto", p=8.4e-6, ci=[6.6e-6, 1.06e-5], trusted=True, rollouts=1e5)
        f.attrs["diagnostics"] = json.dumps([stage_reason, note])
        for name, p, ok, why in [("screen", 2e-5, False, [stage_reason.split(": ", 1)[1]]), ("is", 9e-6, True, [])]:
            s = f.create_group(f"stages/{name}")
            s.attrs.update(p=p, ci=[p / 2, p * 2], trusted=ok, diagnostics=json.dumps(why))
    fig = build_rare_figures(path)["estimates"]
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert texts[0].startswith("trusted: subset (6.0e-06) lies below") and "screen not trusted" not in texts[0]
    assert texts[1:] == ["trusted", "not trusted: only 3.6 effective weighted failures (need 20)"]  # is, screen
    plt.close(fig)
