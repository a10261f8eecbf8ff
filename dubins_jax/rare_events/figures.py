"""Figures of `dubins-jax falsify` and `dubins-jax failure` files, drawn from the file alone.

most_likely_failure   the failure trajectory of z* against the nominal one (z = 0), on C
                      and its δ-band (both edges in the legend), and each restart's ‖z‖
                      along the optimisation
subset_levels         the samples of each subset-simulation level in the plane of the first
                      two start offsets (z₁ = z_x, z₂ = z_y), with how many of the D
                      dimensions of z that plane leaves out, and the level thresholds b_j
                      against the probability p₀^j that each level stands for
estimates             (auto) each stage's p̂ with its 95% interval on a log axis, filled where
                      the stage's checks trust it, hollow and grey where not (its first
                      reason beside it), each subset run's p̂, the screen's two bounds, and
                      the answer: trusted or not, and why
"""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import h5py
import numpy as np

from ..plotting import draw_start, orbit_axes, save_all  # sets matplotlib up (Agg) before pyplot below

# isort: split
import matplotlib.pyplot as plt


def _note(fig, text):
    """A caption under the whole figure (not under one panel, where it would run into the next)."""
    fig.text(0.01, -0.01, textwrap.fill(text, int(fig.get_figwidth() * 17)), ha="left", va="top", fontsize=7.5)


def _hidden_dimensions(g):
    """D − 2, the dimensions of z a plane of (z₁, z₂) leaves out (None if the file does not say D:
    its final-level samples (k, D) are absent)."""
    if "samples" in g and g["samples"].ndim == 2:
        return max(0, int(g["samples"].shape[1]) - 2)
    return None


def build_rare_figures(path) -> dict:
    """{stem: Figure} for every figure the file supports (see the module notes)."""
    figs = {}
    with h5py.File(path, "r") as fh:
        cfg = json.loads(fh.attrs["config"])
        spec, controller = str(fh.attrs["spec"]), str(fh.attrs["controller"])
        if "falsify" in fh:
            g = fh["falsify"]
            a = dict(g.attrs)
            states, nominal = g["states"][()], g["nominal_states"][()]
            hist = g["history_norm"][()]
            hist_g = g["history_g"][()]
            fig, (ax, bx) = plt.subplots(1, 2, figsize=(10.5, 4.6), gridspec_kw={"width_ratios": [1.25, 1]})
            orbit_axes(ax, cfg)
            c, radius, delta = cfg["orbit"]["center"], cfg["orbit"]["radius"], cfg["delta"]
            phi = np.linspace(0, 2 * np.pi, 400)
            for i, rr in enumerate((radius - delta, radius + delta)):
                ax.plot(
                    c[0] + rr * np.cos(phi),
                    c[1] + rr * np.sin(phi),
                    color="0.75",
                    lw=0.6,
                    zorder=1,
                    gid="band_edge",
                    label=f"capture band edges, R ± δ (δ = {delta:g} m)" if i == 0 else None,
                )
            ax.plot(nominal[:, 0], nominal[:, 1], color="tab:blue", lw=1.2, label="nominal (z = 0)")
            ax.plot(states[:, 0], states[:, 1], color="tab:red", lw=1.4, label="most likely failure z*")
            draw_start(ax, nominal[0], "tab:blue")
            draw_start(ax, states[0], "tab:red")
            ax.legend(loc="best", fontsize=8)
            ax.set_title(f"{controller}, {spec}: β = ‖z*‖ = {a['beta']:.3f}", fontsize=10)
            steps = np.arange(hist.shape[0])
            for r in range(hist.shape[1]):
                fail = hist_g[:, r] <= 0
                bx.plot(steps, hist[:, r], color="0.6", lw=0.8)
                bx.plot(steps[fail], hist[fail, r], ".", color="tab:red", ms=2)
            bx.axhline(a["beta"], color="tab:red", ls="--", lw=0.8, label=f"β = {a['beta']:.3f}")
            if np.isfinite(a.get("mc_min_norm", np.inf)):
                bx.axhline(
                    a["mc_min_norm"],
                    color="k",
                    ls=":",
                    lw=0.8,
                    label=f"plain MC ({int(a['mc_rollouts'])} samples): {a['mc_min_norm']:.3f}",
                )
            bx.set_xlabel("gradient step")
            bx.set_ylabel("‖z‖ of each restart (red: failing iterates)")
            bx.legend(fontsize=8)
            bx.grid(alpha=0.3)
            fig.tight_layout()
            _note(
                fig,
                f"Φ(−β) = {a['form_p']:.2e}; re-run through the plain rollout: "
                f"{'fails (verified)' if a['verified'] else 'does not fail'}; "
                f"t_reach {a['t_reach']:.2f} s, final error {a['final_error']:.3f} m; "
                f"{a['rollouts']:.0f} rollout-equivalents.",
            )
            figs["most_likely_failure"] = fig
        if "failure" in fh and str(fh["failure"].attrs["method"]) == "subset":
            g = fh["failure"]
            a = dict(g.attrs)
            lg, lz, thr = g["level_g"][()], g["level_z3"][()], g["thresholds"][()]
            p0 = float(a["p0"])
            fig, (ax, bx) = plt.subplots(1, 2, figsize=(10.5, 4.6))
            cmap = plt.get_cmap("viridis")
            n_lev = lg.shape[0]
            for j in range(n_lev):
                ax.plot(
                    lz[j, :, 0],
                    lz[j, :, 1],
                    ".",
                    ms=1.5,
                    color=cmap(j / max(1, n_lev - 1)),
                    label=f"level {j}" + (f" (g ≤ {thr[j - 1]:.2f})" if j else " (N(0, I))"),
                )
            fail = lg[-1] <= 0
            ax.plot(lz[-1, fail, 0], lz[-1, fail, 1], "x", ms=3, color="tab:red", label="failures (g ≤ 0)")
            ax.set_xlabel("z₁ = z_x (start offset in x, in σ)")
            ax.set_ylabel("z₂ = z_y (start offset in y, in σ)")
            ax.set_aspect("equal")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, markerscale=4, loc="best")
            hidden = _hidden_dimensions(g)
            shown = (
                ""
                if hidden is None
                else f"\nz₁, z₂ shown; {hidden} more dimension{'' if hidden == 1 else 's'} not shown"
            )
            ax.set_title(
                f"{controller}, {spec}: subset simulation, N = {int(a['n_per_level'])} per level{shown}", fontsize=10
            )
            probs = p0 ** np.arange(1, len(thr) + 1)
            bx.semilogx(probs, thr, "o-", color="tab:blue", label="level threshold b_j")
            bx.axhline(0, color="tab:red", lw=0.8)
            bx.semilogx([a["p"]], [0], "s", color="tab:red", label=f"p̂ = {a['p']:.2e}")
            bx.set_xlabel("P(g ≤ b_j) = p₀^j")
            bx.set_ylabel("margin g (s for time specs, m for final_error)")
            bx.invert_xaxis()
            bx.grid(alpha=0.3, which="both")
            bx.legend(fontsize=8)
            fig.tight_layout()
            _note(
                fig,
                f"p_fail = {a['p']:.3e} [{a['ci'][0]:.2e}, {a['ci'][1]:.2e}], CoV {a['cov']:.3f} "
                f"(Au–Beck, chain correlation included; {a['cov_upper']:.3f} if the levels were fully "
                f"correlated), {a['rollouts']:.0f} rollouts; pCN acceptance per level "
                + ", ".join(f"{v:.0%}" for v in g["acceptance"][()])
                + ".",
            )
            figs["subset_levels"] = fig
        if "failure" in fh and "stages" in fh["failure"]:
            figs["estimates"] = _estimates(fh["failure"], controller, spec)
    return figs


def _estimates(g, controller: str, spec: str):
    """The `estimates` figure of an auto file (see the module notes)."""
    a = dict(g.attrs)
    stages = [(name, dict(st.attrs), st) for name, st in g["stages"].items()]
    rows = [("answer (auto)", a, None)] + stages
    fig, ax = plt.subplots(figsize=(13.0, 0.55 * len(rows) + 1.6))
    for i, (_name, at, st) in enumerate(rows):
        y = len(rows) - 1 - i
        p, (lo, hi), ok = float(at["p"]), at["ci"], bool(at["trusted"])
        color = ("tab:red" if i == 0 else "tab:blue") if ok else "0.55"
        if p > 0:
            ax.errorbar(
                [p],
                [y],
                xerr=[[p - max(lo, p * 1e-6)], [hi - p]],
                fmt="o",
                color=color,
                mfc=color if ok else "white",
                capsize=3,
                ms=7 if i == 0 else 5,
            )
        else:
            ax.plot([max(hi, 1e-300)], [y], "<", color=color, mfc="white", ms=7)
        if st is not None and "run_p" in st:
            runs = st["run_p"][()]
            ax.plot(runs[runs > 0], np.full((runs > 0).sum(), y - 0.22), "|", color=color, ms=8)
        why = json.loads(at.get("diagnostics", "[]"))
        if i == 0 and ok:  # a trusted answer's notes, less the stages' own reasons (on their rows)
            why = [w for w in why if not any(w.startswith(f"{n} not trusted:") for n, _, _ in stages)]
        label = ("trusted" if ok else "not trusted") + (f": {why[0]}" if why and not (ok and i) else "")
        ax.annotate(
            textwrap.shorten(label, 95), (1.0, y), xycoords=("axes fraction", "data"), xytext=(6, 0),
            textcoords="offset points", va="center", fontsize=7, color=color,
        )  # fmt: skip
    if "lower_bound" in a and "upper_bound" in a:
        lo_b, hi_b = float(a["lower_bound"]), float(a["upper_bound"])
        # named in the caption: a legend inside the axes hid the subset runs' ticks
        ax.axvspan(max(lo_b, 1e-300), hi_b, color="tab:green", alpha=0.08)
    ax.set_xscale("log")
    ps = [float(r[1]["p"]) for r in rows if float(r[1]["p"]) > 0]
    if ps:  # a decade or so around the estimates, not down to a bound of 0
        ax.set_xlim(min(ps) / 30, min(1.0, max(float(r[1]["ci"][1]) for r in rows) * 3))
    ax.set_yticks(range(len(rows)), [r[0] for r in rows][::-1])
    ax.set_xlabel("failure probability p (95% interval; ticks under subset: its runs)")
    ax.grid(alpha=0.3, which="both", axis="x")
    verdict = "TRUSTED" if a["trusted"] else "NOT TRUSTED"
    ax.set_title(f"{controller}, {spec}: p = {a['p']:.2e} [{a['ci'][0]:.2e}, {a['ci'][1]:.2e}], {verdict}", fontsize=10)
    fig.tight_layout(rect=(0, 0, 0.62, 1))  # the right third for the reasons
    _note(
        fig,
        f"{a['rollouts']:.0f} rollouts in all. Filled: the stage's own checks trust its interval; hollow and "
        "grey: they do not (the reason beside it). The answer pools the trusted stages when they agree.\n"
        "Green: the screen's two bounds on p, which hold for any geometry.",
    )
    return fig


def rare_figures(path, out_dir, fmt: str = "png", dpi: int = 110) -> list:
    """Draw `build_rare_figures(path)` into `out_dir`; returns the paths written."""
    return save_all(build_rare_figures(path), Path(out_dir), fmt, dpi)


__all__ = ["build_rare_figures", "rare_figures"]
