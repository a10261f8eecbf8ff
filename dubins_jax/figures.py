"""Figures drawn from a results file alone (never re-simulated).

`paper_figures(path, out_dir)` writes one file for each of the paper's figures 2–12:
    fig02_clf_trajectory      CLF from the nominal start (paper Fig. 2)
    fig03_clf_control         its yaw rate (Fig. 3)
    fig04_optimal_trajectory  the shooting plan, then its continuation on C (Fig. 4)
    fig05_optimal_control     its bang-off-bang rate (Fig. 5)
    fig06_disturbed_suboptimal  every controller from alternate start 1 (Fig. 6)
    fig07_mclf_disturbed      robust mCLF on the 10 alternate starts (Fig. 7)
    fig08_open_loop_disturbed open loop on the 10 alternate starts (Fig. 8)
    fig09_control_cost        cost-to-reach of the reached samples (Fig. 9)
    fig10_time_cost           t_reach of the reached samples (Fig. 10)
    fig11_time_cost_ecdf      empirical CDF of t_reach over all samples (Fig. 11)
    fig12_control_cost_ecdf   empirical CDF of the cost-to-reach, zero cost shown (Fig. 12)
and success_rates (reached and captured rates with Wilson 95% intervals).

What a reader relies on, and the tests check: every distribution figure says, on the
figure, which samples it counts and how many it leaves out; the control-cost axis shows
the samples whose cost is exactly 0; compared heat-map panels share one colour scale;
positions are in m, times in s, rates in rad/s (the package's lengths are in whatever unit
v is given per second; the labels say m).

Each `*_figures` function has a `build_*` twin that returns {stem: Figure} without saving,
for inspection.
"""

from __future__ import annotations

import itertools
import json
import textwrap
from pathlib import Path

import h5py
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np

from .config import BUILTIN_GAIN_KEYS
from .plotting import COLORS, DEFAULT_DPI, FORMATS, POSITION, draw_start, orbit_axes, save_all, save_figure  # noqa: F401 (FORMATS, POSITION: still reachable here)
from .rare_events.figures import rare_figures
from .results import read_results

LABELS = {
    "control_cost": "control cost ∫u² dt (rad²/s)",
    "t_reach": "time to reach the δ-band (s)",
    "final_error": "final distance to C, | ‖p − c‖ − R | (m)",
    "t_capture": "capture time (s)",
    "lag": "along-track lag |x̃| (m)",
}

# What each distribution counts (the caption under the figure).
CAPTIONS = {
    ("violin", "t_reach"): "Reached samples only: the unreached ones have no t_reach; "
    "their count is under each violin.",
    ("violin", "control_cost"): "Reached samples only, cost ∫u² dt up to t_reach (an unreached "
    "sample's cost runs over the whole horizon, so it is not a cost "
    "to reach); the unreached count is under each violin.",
    ("violin", "final_error"): "Every sample with a finite final state: | ‖p − c‖ − R | at the "
    "horizon, density on a log scale (values below 10⁻⁶ drawn at 10⁻⁶); "
    "the non-finite count is under each violin.",
    ("ecdf", "t_reach"): "Each curve counts all N samples: its height at t is the fraction that "
    "had reached the δ-band by t, so the gap below 1 is the never-reached "
    "fraction (in the legend).",
    ("ecdf", "control_cost"): "Each curve counts all N samples: its height at c is the fraction "
    "that reached the δ-band with cost-to-reach ≤ c; the gap below 1 is "
    "the never-reached fraction, the jump at 0 the samples of cost "
    "exactly 0 (both in the legend). Linear axis below 10⁻², log above.",
    ("ecdf", "final_error"): "Each curve counts all N samples (every sample has a final error); "
    "a gap below 1 would be samples whose state became non-finite.",
}


def _color(name):
    return COLORS.get(name, "tab:gray")


def _caption(fig, ax, text):
    """`text` under everything the axes draw (tick labels included), wrapped to the figure."""
    width = int(fig.get_figwidth() * 16)
    box = matplotlib.text.Annotation(
        textwrap.fill(text, width),
        xy=(0, 0),
        xycoords=lambda renderer: ax.get_tightbbox(renderer),
        xytext=(0, -4),
        textcoords="offset points",
        ha="left",
        va="top",
        fontsize=7.5,
        annotation_clip=False,
        gid="caption",
    )
    fig.add_artist(box)


def _path(ax, states, **kw):
    ax.plot(states[:, 0], states[:, 1], **kw)


def _pose(x0):
    return f"({x0[0]:.2f}, {x0[1]:.2f}, {x0[2]:.2f})"


def _controllers(res):
    """The controller groups, in the config's order (h5py lists groups alphabetically)."""
    skip = {"attrs", "plan", "nominal", "alternates", "cells", "summary"}
    found = [k for k in res if k not in skip]
    try:
        order = [
            c.rpartition(":")[2]  # 'module:attr' → its group, attr
            for c in json.loads(res["attrs"]["config"]).get("controllers", [])
        ]
    except (KeyError, TypeError, ValueError):
        order = []
    return [c for c in order if c in found] + [c for c in found if c not in order]


def _time(n, dt):
    return np.arange(n) * dt


def _counted(res, c, metric):
    """The values a distribution of `metric` shows for controller c, and how many it leaves out.

    t_reach and control_cost: the reached samples (cost-to-reach); final_error: finite ones.
    """
    g = res[c]
    v = np.asarray(g[metric], float)
    keep = np.asarray(g["reached"], bool) if metric in ("t_reach", "control_cost") else np.isfinite(v)
    keep &= np.isfinite(v)
    return v[keep], int(v.size - keep.sum())


def _disturbances_on(cfg: dict) -> list:
    """The disturbances a config turns on, in words: ["start offsets", "constant wind", ...]
    (`cfg` a config's JSON dict; `disturbance.scale` multiplies every σ, not the drift, biases,
    delay or lag)."""
    d = cfg.get("disturbance", {})
    w = d.get("wind", {})
    k = float(d.get("scale", 1.0))

    def on(v, scaled=True):
        return bool(np.any(np.asarray(v, float) != 0)) and (k != 0 or not scaled)

    found = [
        ("start offsets", on(d.get("start_sigma", 0))),
        ("control noise", on(d.get("control_sigma", 0))),
        ("process noise", on(d.get("process_sigma", 0))),
        ("sensor noise", on(d.get("measurement_sigma", 0))),
        ("drift", on(d.get("drift", 0), scaled=False)),
        ("constant wind", on(w.get("mean", 0), scaled=False) or on(w.get("sigma", 0))),
        ("wind gusts", on(w.get("gust_sigma", 0))),
        ("speed error", on(d.get("speed_bias", 0), scaled=False) or on(d.get("speed_sigma", 0))),
        ("turn-radius error", on(d.get("turn_radius_bias", 0), scaled=False) or on(d.get("turn_radius_sigma", 0))),
        (f"actuator delay {int(d.get('actuator_delay', 0))} steps", int(d.get("actuator_delay", 0)) > 0),
        (f"actuator lag τ = {float(d.get('actuator_tau', 0)):g} s", float(d.get("actuator_tau", 0)) > 0),
    ]
    return [name for name, yes in found if yes]


def _samples_text(res, n) -> str:
    """What the n samples are: "4096 disturbed starts" when only the start is disturbed (the
    paper's case), else the samples and every disturbance that is on."""
    try:
        on = _disturbances_on(json.loads(res["attrs"]["config"]))
    except (KeyError, TypeError, ValueError):
        return f"{n} samples"
    if on == ["start offsets"]:
        return f"{n} disturbed starts"
    return f"{n} samples, " + (f"disturbed by {', '.join(on)}" if on else "undisturbed")


def _delta(res):
    """The capture threshold δ (m) of the file's config, None if it has none."""
    try:
        return float(json.loads(res["attrs"]["config"])["delta"])
    except (KeyError, TypeError, ValueError):
        return None


def _delta_line(delta) -> dict:
    return dict(color="k", ls="--", lw=0.9, gid="delta", label=f"δ = {delta:g} m: captured at or below")


def _violins(res, names, metric, prefix=""):
    n = res[names[0]]["attrs"]["n"]
    fig, ax = plt.subplots(figsize=(7, 4))
    data, left_out = zip(*(_counted(res, c, metric) for c in names))
    log = metric == "final_error"  # spans decades: the density is estimated on log10 values
    floor = 1e-6
    pos = [i + 1 for i, d in enumerate(data) if d.size]
    if pos:
        shown = [np.log10(np.maximum(data[i - 1], floor)) if log else data[i - 1] for i in pos]
        parts = ax.violinplot(shown, positions=pos, showmedians=True)
        for body, i in zip(parts["bodies"], pos):
            body.set_color(_color(names[i - 1]))
        for key in ("cmedians", "cmins", "cmaxes", "cbars"):
            parts[key].set_color("k")
            parts[key].set_linewidth(0.8)
    what = "unreached" if metric in ("t_reach", "control_cost") else "non-finite"
    ticks = [
        f"{c}\n{d.size} shown\n{k} {what} left out" if d.size else f"{c}\nnone shown\n{k} {what}"
        for c, d, k in zip(names, data, left_out)
    ]
    ax.set_xticks(np.arange(1, len(names) + 1), ticks, fontsize=8)
    ax.set_xlim(0.4, len(names) + 0.6)
    ax.set_ylabel(LABELS[metric])
    if log:
        ax.yaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"$10^{{{v:g}}}$"))
        ax.yaxis.set_major_locator(matplotlib.ticker.MultipleLocator(1))
        ax.set_ylabel("final distance to C (m), log scale")
        delta = _delta(res)
        if delta:
            ax.axhline(np.log10(delta), **_delta_line(delta))
            ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0), frameon=False)  # off the violins
    counted = "reached samples" if what == "unreached" else "finite samples"
    ax.set_title(f"{prefix}{LABELS[metric]}, {counted} of\n{_samples_text(res, n)}", fontsize=10)
    ax.grid(alpha=0.3, axis="y")
    _caption(fig, ax, CAPTIONS[("violin", metric)])
    return fig


def _ecdf(res, names, metric, prefix=""):
    n = res[names[0]]["attrs"]["n"]
    fig, ax = plt.subplots(figsize=(7, 4))
    for c in names:
        v, left_out = _counted(res, c, metric)
        v = np.sort(v)
        note = []
        if metric in ("t_reach", "control_cost"):
            note.append(f"{left_out / n:.1%} never reached")
        elif left_out:
            note.append(f"{left_out / n:.1%} non-finite")
        if metric in ("control_cost", "final_error") and np.any(v == 0):
            note.append(f"{np.count_nonzero(v == 0) / n:.1%} exactly 0")
        label = f"{c} ({', '.join(note)})" if note else c
        if not v.size:
            ax.plot([], [], color=_color(c), label=label)
            continue
        # Start the curve at 0 on the first value, so a mass at one value is a visible jump.
        x = np.concatenate([v[:1], v])
        y = np.concatenate([[0.0], np.arange(1, v.size + 1) / n])
        ax.step(x, y, where="post", color=_color(c), label=label)
        zero = np.count_nonzero(v == 0) / n
        if zero and metric in ("control_cost", "final_error"):  # the mass at 0, marked
            ax.plot([0.0], [zero], "o", ms=4, color=_color(c), label="_nolegend_", clip_on=False)
    ax.set_xlabel(LABELS[metric])
    ax.set_ylabel(f"fraction of all {n} samples")
    ax.set_ylim(0, 1.02)
    if metric in ("control_cost", "final_error"):
        linthresh = 1e-2 if metric == "control_cost" else 1e-3
        ax.set_xscale("symlog", linthresh=linthresh)
        ax.set_xlim(left=-0.15 * linthresh)  # the jump at 0 off the left spine
    if metric == "final_error" and _delta(res):
        ax.axvline(_delta(res), **_delta_line(_delta(res)))
    ax.set_title(f"{prefix}empirical CDF of {LABELS[metric]},\n{_samples_text(res, n)}", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    _caption(fig, ax, CAPTIONS[("ecdf", metric)])
    return fig


def _rates(res, names):
    n = res[names[0]]["attrs"]["n"]
    fig, ax = plt.subplots(figsize=(max(7, 1.1 * len(names) + 2), 3.8))
    x = np.arange(len(names))
    for off, rate, hatch in ((-0.19, "reached", ""), (0.19, "captured", "//")):
        a = [res[c]["attrs"] for c in names]
        val = np.array([s[f"{rate}_rate"] for s in a])
        err = np.array(
            [[v - s[f"{rate}_rate_lo"] for v, s in zip(val, a)], [s[f"{rate}_rate_hi"] - v for v, s in zip(val, a)]]
        )
        bars = ax.bar(
            x + off,
            val,
            0.36,
            yerr=err,
            capsize=3,
            color=[_color(c) for c in names],
            hatch=hatch,
            edgecolor="k",
            label=rate,
            gid=rate,
        )
        ax.bar_label(bars, [f"{v:.1%}" for v in val], padding=2, fontsize=7, rotation=90 if len(names) > 6 else 0)
    ax.set_xticks(x, names, fontsize=8)
    ax.set_ylim(0, 1.18)
    ax.set_yticks(np.linspace(0, 1, 6))
    ax.set_ylabel("rate (Wilson 95% interval)")
    ax.set_title(f"reached (plain) and captured (hatched),\n{_samples_text(res, n)}", fontsize=10)
    # Above the axes and the two-line title, where no bar can be.
    ax.legend(loc="lower right", bbox_to_anchor=(1.0, 1.16), ncol=2, fontsize=8, frameon=False)
    return fig


def _outcome(g, i=None):
    cap = np.asarray(g["captured"], bool)
    err = np.asarray(g["final_error"], float)
    if i is not None:
        cap, err = cap[i], err[i]
    return "captured" if cap else f"not captured, final error {err:.2f} m"


def build_paper_figures(res: dict) -> dict:
    """The paper's figures 2–12 and success_rates from a `reproduce` file's contents.

    Args:
        res: `read_results(path)` of a `reproduce` file.

    Returns:
        {stem: matplotlib Figure}, in the order they are listed in the module docstring.
    """
    cfg = json.loads(res["attrs"]["config"])
    dt = cfg["dt"]
    names = _controllers(res)
    plan = res["plan"]
    t_join = float(plan["attrs"]["time_to_orbit"])
    n_show = min(
        len(plan["states"]),
        int(np.ceil(t_join / dt)) + int(2 * np.pi * cfg["orbit"]["radius"] / (cfg["vehicle"]["speed"] * dt)),
    )
    u_max = cfg["vehicle"]["speed"] / cfg["vehicle"]["turn_radius"]
    figs = {}

    if "clf" in res.get("nominal", {}):
        nom = res["nominal"]["clf"]
        fig, ax = plt.subplots(figsize=(6, 5))
        orbit_axes(ax, cfg)
        _path(ax, nom["states"], color=_color("clf"), label="loiter CLF")
        draw_start(ax, nom["states"][0], label=f"x0 = {_pose(nom['states'][0])}")
        ax.set_title(f"Fig. 2: loiter CLF from x0 (t_reach = {nom['t_reach']:.2f} s)")
        ax.legend(fontsize=8)
        figs["fig02_clf_trajectory"] = fig
        fig, ax = plt.subplots(figsize=(7, 3))
        ax.plot(_time(len(nom["controls"]), dt), nom["controls"], color=_color("clf"))
        ax.axhline(u_max, color="k", lw=0.5, ls=":")
        ax.axhline(-u_max, color="k", lw=0.5, ls=":")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("u (rad/s)")
        ax.set_title("Fig. 3: loiter CLF control (dotted: ±u_max)")
        ax.grid(alpha=0.3)
        figs["fig03_clf_control"] = fig

    fig, ax = plt.subplots(figsize=(6, 5))
    orbit_axes(ax, cfg)
    j = int(plan["attrs"]["join_index"])
    _path(ax, plan["states"][: j + 1], color="k", lw=2, label=f"plan, T = {t_join:.3f} s", zorder=3)
    # Wider and coloured, above C, so that it is not lost under the dashed circle.
    _path(
        ax,
        plan["states"][j:n_show],
        color="tab:purple",
        lw=3.5,
        alpha=0.45,
        zorder=2,
        label="then on C (one lap)",
        gid="then_on_C",
    )
    ax.plot(*plan["states"][j, :2], "D", color="tab:purple", ms=5, zorder=4, label="joins C")
    draw_start(ax, plan["x0"], label=f"x0 = {_pose(plan['x0'])}")
    ax.set_title(f"Fig. 4: {plan['attrs'].get('method', 'shooting')} plan from x0")
    ax.legend(fontsize=8)
    figs["fig04_optimal_trajectory"] = fig

    fig, ax = plt.subplots(figsize=(7, 3))
    knots = np.asarray(plan["knots_controls"], float)
    tk = np.concatenate([[0.0], np.cumsum(plan["knots_durations"])])
    word = plan["attrs"].get("word", "")
    # baseline=None: no vertical edges down to 0 at the first and the last knot.
    ax.stairs(knots, tk, baseline=None, color="k", lw=2, label=f"planned u{' (' + word + ')' if word else ''}")
    n_u = min(n_show, len(plan["controls"]))
    ax.step(
        _time(n_u, dt),
        plan["controls"][:n_u],
        where="post",
        color="tab:gray",
        lw=1,
        label="on the rollout grid (interval means), then v/R on C",
    )
    ax.axhline(u_max, color="k", lw=0.5, ls=":")
    ax.axhline(-u_max, color="k", lw=0.5, ls=":")
    ax.axvline(t_join, color="tab:purple", lw=0.8, ls="--", label=f"joins C, t = {t_join:.3f} s")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("u (rad/s)")
    ax.set_ylim(-1.25 * u_max, 1.25 * u_max)
    ax.set_title(f"Fig. 5: optimal control ({plan['attrs'].get('method', 'shooting')} plan; dotted: ±u_max)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    figs["fig05_optimal_control"] = fig

    alts = res.get("alternates", {})
    if alts:
        fig, ax = plt.subplots(figsize=(6, 5))
        orbit_axes(ax, cfg)
        _path(ax, plan["states"][:n_show], color="k", lw=1.5, label="plan (from the nominal x0)")
        for name in names:
            if name in alts:
                _path(ax, alts[name]["states"][0], color=_color(name), lw=1, label=f"{name}: {_outcome(alts[name], 0)}")
        x0 = alts[names[0]]["x0"][0]
        draw_start(ax, x0, label=f"start = {_pose(x0)}")
        n_alt = len(alts[names[0]]["x0"])
        ax.set_title(f"Fig. 6: alternate start 1 of {n_alt}, every controller", fontsize=10)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
        figs["fig06_disturbed_suboptimal"] = fig
        for fig_no, name, title in ((7, "mclf", "robust mCLF"), (8, "open_loop", "open-loop plan")):
            if name not in alts:
                continue
            a = alts[name]
            cap = np.asarray(a["captured"], bool)
            fig, ax = plt.subplots(figsize=(6, 5))
            orbit_axes(ax, cfg)
            _path(ax, plan["states"][:n_show], color="k", lw=1.5, label="plan (from the nominal x0)")
            for i in range(len(a["x0"])):
                first = i == int(np.argmax(cap == cap[i]))
                label = (f"captured ({cap.sum()})" if cap[i] else f"not captured ({(~cap).sum()})") if first else None
                _path(
                    ax,
                    a["states"][i],
                    color=_color(name),
                    lw=0.9 if cap[i] else 0.8,
                    ls="-" if cap[i] else ":",
                    alpha=0.85,
                    label=label,
                )
                draw_start(ax, a["x0"][i], color=_color(name))
                ax.annotate(
                    str(i + 1),
                    a["x0"][i][:2],
                    xytext=(3, 3),
                    textcoords="offset points",
                    fontsize=6,
                    color=_color(name),
                )
            ax.set_title(
                f"Fig. {fig_no}: {title} on the {len(cap)} alternate starts ({cap.sum()}/{len(cap)} captured)",
                fontsize=10,
            )
            ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
            stem = "fig07_mclf_disturbed" if fig_no == 7 else "fig08_open_loop_disturbed"
            figs[stem] = fig

    for fig_no, metric, stem in ((9, "control_cost", "fig09_control_cost"), (10, "t_reach", "fig10_time_cost")):
        figs[stem] = _violins(res, names, metric, f"Fig. {fig_no}: ")
    for fig_no, metric, stem in (
        (11, "t_reach", "fig11_time_cost_ecdf"),
        (12, "control_cost", "fig12_control_cost_ecdf"),
    ):
        figs[stem] = _ecdf(res, names, metric, f"Fig. {fig_no}: ")
    figs["success_rates"] = _rates(res, names)
    return figs


def paper_figures(path, out_dir, res=None, fmt: str = "png", dpi: int = DEFAULT_DPI) -> list:
    """Draw the paper's figures 2–12 from a `reproduce` results file into `out_dir`.

    Args:
        path: the results file; res: its `read_results` contents, if already read.
        fmt: "png", "pdf" or "svg"; dpi: resolution of raster output.

    Returns:
        the paths written.
    """
    res = res if res is not None else read_results(path)
    return save_all(build_paper_figures(res), out_dir, fmt, dpi)


def _trajectory_figure(res, cfg, names):
    """Small multiples: one panel per controller with its stored trajectories."""
    names = [c for c in names if "trajectories" in res[c]]
    cols = min(4, len(names))
    rows = -(-len(names) // cols)
    fig, axs = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.4 * rows), squeeze=False, sharex=True, sharey=True)
    plan = res.get("plan")
    for ax, c in zip(axs.ravel(), names):
        orbit_axes(ax, cfg)
        if plan is not None:
            j = int(plan["attrs"]["join_index"])
            _path(ax, plan["states"][: j + 1], color="k", lw=1.2, label="plan", zorder=3)
        states = res[c]["trajectories"]["states"]
        k = len(states)
        alpha = float(np.clip(3.0 / np.sqrt(max(k, 1)), 0.15, 0.9))
        for i, s in enumerate(states):
            _path(ax, s, color=_color(c), lw=0.7, alpha=alpha, label=f"{k} samples" if i == 0 else None)
        ax.set_title(c, fontsize=9)
        ax.legend(fontsize=7, loc="upper right")
    for ax in axs.ravel()[len(names) :]:
        ax.set_visible(False)
    fig.suptitle("stored sample trajectories, one panel per controller", fontsize=10)
    fig.tight_layout()
    return fig


def build_study_figures(res: dict) -> dict:
    """Distributions, success rates and stored trajectories of a study's contents: {stem: Figure}."""
    cfg = json.loads(res["attrs"]["config"])
    names = _controllers(res)
    figs = {f"distribution_{m}": _violins(res, names, m) for m in ("t_reach", "control_cost", "final_error")}
    figs.update({f"ecdf_{m}": _ecdf(res, names, m) for m in ("t_reach", "control_cost", "final_error")})
    figs["success_rates"] = _rates(res, names)
    if any("trajectories" in res[c] for c in names):
        figs["trajectories"] = _trajectory_figure(res, cfg, names)
    return figs


def study_figures(path, out_dir, res=None, fmt: str = "png", dpi: int = DEFAULT_DPI) -> list:
    """Distributions, success rates and stored trajectories of a study (or reproduce) file."""
    res = res if res is not None else read_results(path)
    return save_all(build_study_figures(res), out_dir, fmt, dpi)


def _axes_of(keys):
    """The two heat-map axes: the main axes if the sweep has them, else its first two keys."""
    main = [k for k in ("vehicle.turn_radius", "tracker.lookahead") if k in keys]
    rest = [k for k in keys if k not in main]
    return (main + rest)[:2]


def _decode(col):
    return np.array([v.decode() if isinstance(v, bytes) else v for v in col])


def _fmt(v):
    return f"{v:g}" if isinstance(v, (float, np.floating)) else str(v)


def _grid_values(rows, axes, metric):
    """(ys, xs, z) with z[yi, xi] the metric of the cell (xs[xi], ys[yi])."""
    xs = list(dict.fromkeys(_decode(rows[axes[0]])))
    ys = list(dict.fromkeys(_decode(rows[axes[1]])))
    z = np.full((len(ys), len(xs)), np.nan)
    for r in rows:
        z[ys.index(_decode([r[axes[1]]])[0]), xs.index(_decode([r[axes[0]]])[0])] = r[metric]
    return ys, xs, z


# Below this reached rate a cell's median control cost is mostly of samples that never reached
# the band (their cost runs over the whole horizon): it is no cost to reach, and is marked.
FEW_REACHED = 0.5
FEW_REACHED_NOTE = (
    f"hatched: fewer than {FEW_REACHED:.0%} of the samples reached the δ-band, so the median "
    "is mostly of whole-horizon costs, not costs to reach"
)


def _not_a_gain_of(controller: str, key: str) -> bool:
    """Whether the swept `key` is a gain of other controllers only: `gains.NAME...` of another
    NAME, or a section key (`clf.a`, `tracker.k_y`, ...) that only other built-ins read."""
    parts = key.split(".")
    if parts[0] == "gains" and len(parts) >= 2:
        return parts[1] != controller
    readers = [c for c, fields in BUILTIN_GAIN_KEYS.items() if key in fields.values()]
    return bool(readers) and controller not in readers


def _panel_title(controller: str, keys) -> str:
    """The controller, and the swept keys its results do not depend on (drawn along them all
    the same)."""
    free = [k for k in keys if _not_a_gain_of(controller, k)]
    return controller + (f"\n(does not depend on {', '.join(free)})" if free else "")


def _heatmaps(table, controllers, axes, metric, label, cmap):
    """One panel per controller, one colour scale and one colour bar for all of them, the value
    written in each cell; for the median control cost, the cells where few samples reached
    hatched (`FEW_REACHED`)."""
    rows_of = [table[_decode(table["controller"]) == c] for c in controllers]
    grids = [_grid_values(rows, axes, metric) for rows in rows_of]
    hatch = metric == "control_cost_median" and "reached_rate" in (table.dtype.names or ())
    reached = [_grid_values(rows, axes, "reached_rate")[2] for rows in rows_of] if hatch else [None] * len(grids)
    if metric.endswith("_rate"):
        vmin, vmax = 0.0, 1.0
    else:
        finite = np.concatenate([z[np.isfinite(z)] for _, _, z in grids] + [np.zeros(0)])
        vmin, vmax = 0.0, (float(finite.max()) if finite.size and finite.max() > 0 else 1.0)
    cols = min(4, len(controllers))  # more panels wrap onto further rows
    rows = -(-len(controllers) // cols)
    fig, axs = plt.subplots(
        rows, cols, figsize=(3.9 * cols + 1.2, 3.5 * rows + 0.3), squeeze=False, layout="constrained"
    )
    panels = axs.ravel()[: len(controllers)]
    for ax in axs.ravel()[len(controllers) :]:
        ax.set_visible(False)
    norm = matplotlib.colors.Normalize(vmin, vmax)
    marked = False
    for ax, c, (ys, xs, z), rz in zip(panels, controllers, grids, reached):
        im = ax.imshow(z, origin="lower", aspect="auto", cmap=cmap, norm=norm)
        for yi in range(len(ys)):
            for xi in range(len(xs)):
                v = z[yi, xi]
                text = "–" if not np.isfinite(v) else (f"{v:.1%}" if metric.endswith("_rate") else f"{v:.3g}")
                ax.text(
                    xi,
                    yi,
                    text,
                    ha="center",
                    va="center",
                    fontsize=8,
                    color="w" if np.isfinite(v) and norm(v) < 0.55 else "k",
                )
                if rz is not None and np.isfinite(rz[yi, xi]) and rz[yi, xi] < FEW_REACHED:
                    ax.add_patch(
                        matplotlib.patches.Rectangle(
                            (xi - 0.5, yi - 0.5),
                            1,
                            1,
                            fill=False,
                            hatch="///",
                            edgecolor="0.6",
                            lw=0,
                            gid="few_reached",
                        )
                    )
                    marked = True
        ax.set_xticks(np.arange(len(xs)), [_fmt(v) for v in xs])
        ax.set_yticks(np.arange(len(ys)), [_fmt(v) for v in ys])
        ax.set_xlabel(axes[0])
        ax.set_ylabel(axes[1])
        ax.set_title(_panel_title(c, axes), fontsize=10 if "\n" in _panel_title(c, axes) else None)
    fig.colorbar(
        im,
        ax=axs.ravel().tolist(),
        shrink=0.85 if rows == 1 else 0.6,
        label=f"{label} (one scale for all panels)" if len(controllers) > 1 else label,
    )
    if marked:
        few = matplotlib.patches.Patch(facecolor="w", edgecolor="0.6", hatch="///", label=FEW_REACHED_NOTE)
        fig.legend(handles=[few], loc="outside lower left", fontsize=8, frameon=False)
    return fig


def _switch_lines(table, xkey, switch, controllers):
    """Captured rate, median final error and median lag against `xkey`, a line per
    controller, solid / dashed for the two values of the on-off key `switch`."""
    fig, axs = plt.subplots(1, 3, figsize=(15, 4.4))
    panels = (
        ("captured_rate", "captured rate", "linear"),
        ("final_error_median", "median final error | ‖p − c‖ − R | (m)", "symlog"),
        ("lag_median", "median along-track lag |x̃| (m)", "symlog"),
    )
    states = list(dict.fromkeys(_decode(table[switch])))
    styles = {v: ("-" if v.lower() in ("false", "0") else "--") for v in states}
    for ax, (metric, label, scale) in zip(axs, panels):
        for c in controllers:
            for v in states:
                rows = table[(_decode(table["controller"]) == c) & (_decode(table[switch]) == v)]
                if not len(rows) or not np.isfinite(rows[metric]).any():
                    continue
                ax.plot(
                    rows[xkey],
                    rows[metric],
                    styles[v],
                    marker="o",
                    ms=3,
                    color=_color(c),
                    label=c if styles[v] == "-" else None,
                )
        ax.set_xlabel(xkey)
        ax.set_title(label, fontsize=10)
        if scale == "symlog":
            ax.set_yscale("symlog", linthresh=1e-3)
        else:
            ax.set_ylim(0, 1.05)
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=7, loc="lower left")
    handles = [axs[2].plot([], [], "k" + styles[v], label=f"{switch} = {v}")[0] for v in states]
    axs[2].legend(handles=handles, fontsize=7, loc="lower right")
    fig.suptitle(f"{', '.join(controllers)}: against {xkey}, {switch} off (solid) and on (dashed)", fontsize=9)
    fig.tight_layout()
    return fig


SWEEP_METRICS = (
    ("captured_rate", "captured rate", "viridis"),
    ("control_cost_median", "median control cost to reach, ∫u² dt (rad²/s)", "magma"),
)


def build_sweep_figures(path) -> dict:
    """Heat maps (or lines, for one grid key) of captured rate and median cost per controller;
    for a numeric key against an on-off key, also lines of captured rate, error and lag.

    Returns:
        {stem: Figure}.
    """
    with h5py.File(path, "r") as fh:
        grid = json.loads(fh.attrs["grid"])
        table = fh["summary"][()]
    keys = grid["keys"]
    controllers = list(dict.fromkeys(_decode(table["controller"])))
    axes = _axes_of(keys)
    others = [k for k in keys if k not in axes]
    other_values = [list(dict.fromkeys(_decode(table[k]))) for k in others]
    figs = {}
    switches = [k for k in keys if all(isinstance(v, bool) for v in grid["values"][keys.index(k)])]
    numeric = [k for k in keys if table.dtype[k].kind == "f"]
    if len(keys) == 2 and len(switches) == 1 and len(numeric) == 1:
        stem = f"sweep_lines_{numeric[0].split('.')[-1]}_{switches[0].split('.')[-1]}"
        figs[stem] = _switch_lines(table, numeric[0], switches[0], controllers)
    for combo in itertools.product(*other_values) if others else [()]:
        mask = np.ones(len(table), bool)
        for k, v in zip(others, combo):
            mask &= _decode(table[k]) == v
        suffix = "".join(f"_{k.split('.')[-1]}={_fmt(v)}" for k, v in zip(others, combo))
        for metric, label, cmap in SWEEP_METRICS:
            if len(axes) == 1:  # one panel, a line per controller
                fig, ax = plt.subplots(figsize=(6.5, 4), layout="constrained")
                numeric = table.dtype[axes[0]].kind == "f"  # then at its values, not evenly spaced
                few = metric == "control_cost_median" and "reached_rate" in (table.dtype.names or ())
                marked = False
                for c in controllers:
                    rows = table[mask & (_decode(table["controller"]) == c)]
                    xv = _decode(rows[axes[0]])
                    at = xv.astype(float) if numeric else np.arange(len(xv))
                    free = _not_a_gain_of(c, axes[0])
                    ax.plot(
                        at,
                        rows[metric],
                        "o-",
                        color=_color(c),
                        label=f"{c} (does not depend on {axes[0]})" if free else c,
                    )
                    if few:
                        low = rows["reached_rate"] < FEW_REACHED
                        marked |= bool(low.any())
                        ax.plot(at[low], rows[metric][low], "o", ms=11, mfc="none", mec="k", gid="few_reached")
                if marked:
                    ring = matplotlib.lines.Line2D([], [], ls="", marker="o", ms=11, mfc="none", mec="k")
                    note = FEW_REACHED_NOTE.replace("hatched", "ringed")
                    fig.legend(handles=[ring], labels=[note], loc="outside lower left", fontsize=8, frameon=False)
                ax.set_xticks(at, [_fmt(v) for v in xv])
                ax.set_xlabel(axes[0])
                ax.set_ylabel(label)
                if metric == "captured_rate":
                    ax.set_ylim(0, 1.05)
                else:
                    ax.set_ylim(bottom=0)
                ax.grid(alpha=0.3)
                ax.legend(fontsize=8)
            else:
                fig = _heatmaps(table[mask], controllers, axes, metric, label, cmap)
            fig.suptitle(f"{label}{' (' + suffix.strip('_') + ')' if suffix else ''}")
            figs[f"sweep_{metric}{suffix}"] = fig
    return figs


def sweep_figures(path, out_dir, fmt: str = "png", dpi: int = DEFAULT_DPI) -> list:
    """Draw `build_sweep_figures(path)` into `out_dir`; returns the paths written."""
    return save_all(build_sweep_figures(path), out_dir, fmt, dpi)


def plot_file(path, out_dir, fmt: str = "png", dpi: int = DEFAULT_DPI) -> list:
    """Every figure a results file supports: sweep heat maps, or study / paper figures.

    Args:
        fmt: "png", "pdf" or "svg"; dpi: resolution of raster output.
    """
    with h5py.File(path, "r") as fh:
        kind = "sweep" if "cells" in fh else "paper" if "alternates" in fh else "study"
        kind = "tune" if fh.attrs.get("kind") == "tune" else kind
        kind = "rare" if fh.attrs.get("kind") in ("falsify", "failure") else kind
    if kind == "rare":  # `dubins-jax falsify` and `failure`
        return rare_figures(path, out_dir, fmt, dpi)
    if kind == "tune":
        return [tune_figure(path, Path(out_dir) / f"tune_objective.{fmt}", dpi)]
    if kind == "sweep":
        return sweep_figures(path, out_dir, fmt, dpi)
    res = read_results(path)
    written = study_figures(path, out_dir, res, fmt, dpi)
    if kind == "paper":
        written += paper_figures(path, out_dir, res, fmt, dpi)
    return written


# ---------------------------------------------------------------- tuning (`dubins-jax tune`)


def build_tune_figure(path):
    """The objective of a `tune` results file against rollouts spent, for the gradient
    search and random search; the three validated values with their 95% intervals; and the
    paired differences tuned − default and tuned − random search with theirs.

    Every search and validation value is drawn as the loss that was minimised (a captured rate
    as its miss rate 1 − captured), so lower is better on those panels.  For capture the smooth
    objective the gradient descends, mean softplus(e_H/τ)/ln 2, bounds the miss rate from above
    but is no rate (it exceeds 1 far from the band): it gets its own axis, on the right.  The
    paired differences are in the units `tune` prints them in (a difference of captured rates
    for capture): independent intervals of two values on the same draws can overlap where
    their paired difference is clearly not 0.  A file without them (`paired_differences`
    absent or empty) is drawn without that panel.
    """
    with h5py.File(path, "r") as fh:
        label, objective = str(fh.attrs["label"]), str(fh.attrs["objective"])
        g = {k: fh["gradient"][k][()] for k in ("rollouts", "smooth", "exact")}
        r = {k: fh["random_search"][k][()] for k in ("rollouts", "exact", "best_so_far")}
        val = json.loads(fh.attrs["validated"])
        diffs = json.loads(fh.attrs.get("paired_differences", "{}") or "{}")
    miss = objective == "capture"
    name = "miss rate 1 − captured" if miss else label
    widths = [2.2, 1, 1] if diffs else [2.2, 1]
    fig, axs = plt.subplots(1, len(widths), figsize=(3.7 * sum(widths), 4.2), gridspec_kw={"width_ratios": widths})
    ax, bx = axs[0], axs[1]
    ax.plot(
        g["rollouts"],
        g["exact"],
        ".",
        color="tab:blue",
        alpha=0.35,
        ms=4,
        label=f"gradient: {'miss rate' if miss else 'exact objective'} of each step's batch",
    )
    k = max(1, len(g["exact"]) // 10)
    if len(g["exact"]) >= k:
        mean = np.convolve(g["exact"], np.ones(k) / k, mode="valid")
        ax.plot(
            g["rollouts"][k - 1 :],
            mean,
            color="tab:blue",
            label=f"gradient: running mean of {k} steps" if k > 1 else "gradient: exact objective, joined",
        )
    # The smooth objective: for capture on its own axis (a bound, not a rate); else beside the
    # exact one, in the same units.
    sx = ax.twinx() if miss else ax
    smooth_label = "gradient: smooth objective" + (" (right axis)" if miss else "")
    sx.plot(g["rollouts"], g["smooth"], "--", color="tab:blue", lw=1, label=smooth_label, gid="smooth")
    ax.plot(
        r["rollouts"],
        r["exact"],
        ".",
        color="tab:orange",
        alpha=0.35,
        ms=4,
        label="random search: each point (common batch)",
    )
    ax.step(r["rollouts"], r["best_so_far"], where="post", color="tab:orange", label="random search: best so far")
    ax.set_xlabel("rollouts spent")
    ax.set_ylabel(name if miss else f"{label}\n(exact; smooth dashed)")
    if miss:  # a rate: a linear axis from 0 (a log axis cannot show a batch with no miss)
        seen = np.concatenate([np.asarray(g["exact"], float), np.asarray(r["exact"], float), [1e-3]])
        ax.set_ylim(0, min(1.02, 1.08 * np.nanmax(seen)))
        sx.set_ylabel("smooth objective (a bound ≥ miss rate, not a rate)", color="tab:blue")
        sx.set_ylim(bottom=0)
    handles = [h for a in ([ax, sx] if miss else [ax]) for h in a.get_legend_handles_labels()[0]]
    ax.legend(handles=handles, fontsize=7)
    ax.set_title("search (training draws)")
    names = ("default", "tuned", "random_search")
    for i, m in enumerate(names):
        e = val[m]
        v, lo, hi = (1 - e["value"], 1 - e["hi"], 1 - e["lo"]) if miss else (e["value"], e["lo"], e["hi"])
        bx.errorbar(
            [i], [v], yerr=[[v - lo], [hi - v]], fmt="o", capsize=5, color=("tab:gray", "tab:blue", "tab:orange")[i]
        )
    bx.set_xticks(range(3), ["default", "tuned", "random\nsearch"])
    bx.set_xlim(-0.5, 2.5)
    bx.set_ylabel(name)
    n = val["default"]["n"]
    bx.set_title(f"validation ({n} held-out samples)")
    caption = f"95% {'Wilson' if miss else 'bootstrap'} intervals, all three on the same held-out draws"
    if diffs:
        _paired_panel(axs[2], diffs, miss, label)
        caption += "; right: paired bootstrap 95% intervals of the differences on those draws."
    else:
        caption += "; this file stores no paired differences."
    _caption(fig, bx, caption)
    fig.tight_layout()
    return fig


def _paired_panel(ax, diffs: dict, miss: bool, label: str):
    """tuned − each other method on the same draws, the value and the interval written above."""
    ends = [0.0]
    for i, (k, d) in enumerate(diffs.items()):
        v, lo, hi = (float(d[x]) + 0.0 for x in ("value", "lo", "hi"))  # + 0.0: no "-0.0000"
        clear = lo > 0 or hi < 0
        color = "tab:blue" if clear else "0.45"
        ax.errorbar([i], [v], yerr=[[v - lo], [hi - v]], fmt="o", capsize=5, color=color, gid=k)
        ax.annotate(
            f"{v:+.4f}\n[{lo:+.4f}, {hi:+.4f}]\n{'excludes 0' if clear else 'includes 0'}",
            (i, hi),
            xytext=(0, 5),
            textcoords="offset points",
            ha="center",
            va="bottom",
            fontsize=7,
            color=color,
        )
        ends += [lo, hi]
    ax.axhline(0, color="k", lw=0.8)
    span = max(ends) - min(ends) or 1e-3
    ax.set_ylim(min(ends) - 0.08 * span, max(ends) + 0.4 * span)  # room for the text above
    ax.set_xticks(range(len(diffs)), [k.replace("tuned - ", "tuned −\n").replace("_", " ") for k in diffs])
    ax.set_xlim(-0.6, len(diffs) - 0.4)
    ax.set_ylabel("Δ captured rate (> 0: tuned captures more)" if miss else f"Δ {label}")
    ax.set_title("paired difference (same draws)")


def tune_figure(path, out_file, dpi: int = DEFAULT_DPI) -> Path:
    """Draw `build_tune_figure(path)` to `out_file` (its suffix gives the format); returns it."""
    out_file = Path(out_file)
    fmt = out_file.suffix.lstrip(".") or "png"
    return save_figure(build_tune_figure(path), out_file.parent, out_file.stem, fmt, dpi)
