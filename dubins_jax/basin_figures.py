"""Figures of a basin file (`dubins-jax basin`), drawn from the file alone.

    basin_capture         capture probability, one row per controller, one column per heading
                          slice, one colour scale for all panels, C drawn, axes in m
    basin_time_ratio      t_reach / T* on one shared scale (grey: never reached)
    basin_t_star          the exact minimum time T* itself
    basin_boundary        the basin's boundary (capture probability 0.5) of every controller
    basin_diff_A_B        capture probability of A minus that of B (`plot --diff A,B`)

Every figure says under it the grid's size, the repeats and what the colour means.  Headings:
every slice of the grid up to `MAX_SLICES`, else that many evenly spaced (named in the caption).
"""

from __future__ import annotations

import json
import textwrap

import h5py
import matplotlib

matplotlib.use("Agg")
import matplotlib.colors
import matplotlib.lines
import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np

from .plotting import COLORS, DEFAULT_DPI, orbit_axes, save_all

MAX_SLICES = 6


class _Basin:
    """What the figures read from a basin file."""

    def __init__(self, fh: h5py.File):
        self.cfg = json.loads(fh.attrs["config"])
        self.controllers = [c.rpartition(":")[2] for c in self.cfg["controllers"]]
        self.repeats = int(fh.attrs["repeats"])
        self.n_steps = int(fh.attrs["n_steps"])
        cx, cy = self.cfg["orbit"]["center"]
        self.x, self.y, self.theta = fh["x"][()] + cx, fh["y"][()] + cy, fh["theta"][()]
        n = len(self.theta)
        spread = {round(i) for i in np.linspace(0, n - 1, MAX_SLICES)}
        self.slices = list(range(n)) if n <= MAX_SLICES else sorted(spread)
        self.t_star = fh["t_star"][()]
        self.maps = {c: {k: fh[c][k][()] for k in fh[c] if fh[c][k].ndim == 3} for c in self.controllers}
        self.summary = {c: dict(fh[c].attrs) for c in self.controllers}

    def size_text(self) -> str:
        nt, ny, nx = self.t_star.shape
        horizon = self.n_steps * self.cfg["dt"]
        return (
            f"Grid {nx} × {ny} × {nt} (x × y × θ) = {nx * ny * nt:,} starts, {self.repeats} "
            f"repeat{'s' if self.repeats != 1 else ''} each under the config's disturbances, horizon {horizon:g} s, "
            f"r = {self.cfg['vehicle']['turn_radius']:g}, R = {self.cfg['orbit']['radius']:g}."
        )

    def slice_text(self) -> str:
        shown = ", ".join(f"{self.theta[k]:.2f}" for k in self.slices)
        every = "every heading of the grid" if len(self.slices) == len(self.theta) else f"{len(self.slices)} of its"
        return f"Columns: start heading θ (rad) = {shown} ({every} {len(self.theta)} headings)."


def _caption(fig, text: str) -> None:
    fig.text(0.01, -0.01, "\n".join(textwrap.wrap(text, 150)), ha="left", va="top", fontsize=8.5)


def _panels(b: _Basin, rows: int):
    cols = len(b.slices)
    fig, axes = plt.subplots(
        rows,
        cols,
        figsize=(2.4 * cols + 1.2, 2.3 * rows + 0.7),
        squeeze=False,
        sharex=True,
        sharey=True,
        layout="constrained",
    )
    return fig, axes


def _decorate(ax, b: _Basin, k: int, row: int, label: str) -> None:
    orbit_axes(ax, b.cfg)
    ax.set_xlim(b.x[0], b.x[-1])
    ax.set_ylim(b.y[0], b.y[-1])
    for axis in (ax.xaxis, ax.yaxis):  # neighbouring panels' end ticks would run into each other
        axis.set_major_locator(matplotlib.ticker.MaxNLocator(4, prune="both"))
    if row == 0:
        ax.set_title(f"θ = {b.theta[k]:.2f} rad", fontsize=9)
    if ax.get_subplotspec().is_first_col():
        ax.set_ylabel(f"{label}\ny (m)", fontsize=9)
    else:
        ax.set_ylabel("")
    if not ax.get_subplotspec().is_last_row():
        ax.set_xlabel("")


def _mesh(ax, b: _Basin, values, **kw):
    return ax.pcolormesh(b.x, b.y, values, shading="nearest", rasterized=True, **kw)


def _map_figure(b: _Basin, rows, title, colour, caption, **kw):
    """Small multiples: one row per (label, (θ, y, x) map), one column per heading slice."""
    extend = kw.pop("extend", "neither")
    fig, axes = _panels(b, len(rows))
    mesh = None
    for r, (label, values) in enumerate(rows):
        for j, k in enumerate(b.slices):
            mesh = _mesh(axes[r, j], b, values[k], **kw)
            _decorate(axes[r, j], b, k, r, label)
    fig.colorbar(mesh, ax=axes, shrink=0.6 if len(rows) > 2 else 1.0, label=colour, extend=extend, aspect=30)
    fig.suptitle(title, fontsize=12)
    _caption(fig, f"{b.size_text()} {b.slice_text()} Colour: {caption}")
    return fig


def _cmap(name, bad="0.82"):
    return plt.get_cmap(name).with_extremes(bad=bad)


def build_basin_figures(path, diff=None) -> dict:
    """{stem: Figure} of a basin file; `diff` = (A, B) adds the difference map of A − B."""
    with h5py.File(path, "r") as fh:
        b = _Basin(fh)
    figs = {}
    figs["basin_capture"] = _map_figure(
        b,
        [(c, b.maps[c]["captured"]) for c in b.controllers],
        "Capture probability from each start",
        "capture probability (fraction of repeats captured)",
        "the fraction of the repeats from that start (x, y, θ) that were captured (in the δ-band "
        f"δ = {b.cfg['delta']:g} m from some time to the horizon), one scale from 0 to 1 for every panel; "
        "C dashed.",
        cmap=_cmap("viridis"),
        vmin=0.0,
        vmax=1.0,
    )
    ratios = np.concatenate([b.maps[c]["time_ratio"].ravel() for c in b.controllers])
    finite = ratios[np.isfinite(ratios)]
    hi = float(np.clip(np.percentile(finite, 99), 1.5, 4.0)) if finite.size else 2.0
    figs["basin_time_ratio"] = _map_figure(
        b,
        [(c, b.maps[c]["time_ratio"]) for c in b.controllers],
        "Time to reach the δ-band over the exact minimum time T*",
        "t_reach / T*",
        f"the median t_reach over the repeats that reached, divided by T* (the exact time to join C "
        f"tangentially), on one scale from 0.5 to {hi:.2g} for every panel, white at 1 (red: slower than T*, "
        "blue: faster, which the δ-band allows; values beyond the scale take its end colour); grey: never "
        "reached within the horizon, or T* not computed. "
        "A ratio below 1 is possible: t_reach counts the entry into the δ-band, T* the tangent join of C.",
        cmap=_cmap("RdBu_r", bad="0.6"),
        norm=matplotlib.colors.TwoSlopeNorm(vmin=0.5, vcenter=1.0, vmax=hi) if hi > 1.0 else None,
        extend="both",
    )
    figs["basin_t_star"] = _map_figure(
        b,
        [("T*", b.t_star)],
        "Exact minimum time T* to join C",
        "T* (s)",
        "T*, the exact minimum time from that start to a tangent pose on C (the float64 exact Dubins "
        "solver, nominal vehicle, no disturbance); grey: not computed (basin.t_star = false).",
        cmap=_cmap("plasma"),
    )
    figs["basin_boundary"] = _boundary(b)
    if diff:
        a, c = diff
        figs[f"basin_diff_{a}_{c}"] = _map_figure(
            b,
            [(f"{a} − {c}", b.maps[a]["captured"] - b.maps[c]["captured"])],
            f"Capture probability of {a} minus {c}",
            f"capture probability, {a} − {c}",
            f"red: {a} captures more often from that start, blue: {c} does, white: the same; one scale from −1 to 1.",
            cmap=_cmap("RdBu_r"),
            vmin=-1.0,
            vmax=1.0,
        )
    return figs


def _boundary(b: _Basin):
    """One row per controller: where it captures in most repeats (filled) and the 0.5 contour."""
    fig, axes = _panels(b, len(b.controllers))
    for r, c in enumerate(b.controllers):
        color = COLORS.get(c, "tab:gray")
        for j, k in enumerate(b.slices):
            ax = axes[r, j]
            values = b.maps[c]["captured"][k]
            fill = matplotlib.colors.ListedColormap([(1.0, 1.0, 1.0, 1.0), matplotlib.colors.to_rgba(color, 0.35)])
            _mesh(ax, b, (values >= 0.5).astype(float), cmap=fill, vmin=0.0, vmax=1.0)
            if len(b.x) > 1 and len(b.y) > 1 and np.nanmin(values) < 0.5 < np.nanmax(values):
                ax.contour(b.x, b.y, values, levels=[0.5], colors=[color], linewidths=1.2)
            _decorate(ax, b, k, r, c)
    fig.suptitle("Basin boundary: where the capture probability crosses 0.5", fontsize=12)
    _caption(
        fig,
        f"{b.size_text()} {b.slice_text()} Colour: filled where the controller captured in at least half "
        "the repeats from that start, white elsewhere; the line is the contour at capture probability 0.5 "
        "(from the capture map; none where a panel is all one side). C dashed.",
    )
    return fig


def basin_figures(path, out_dir, fmt: str = "png", dpi: int = DEFAULT_DPI, diff=None) -> list:
    """Write the figures of `build_basin_figures` into `out_dir`; returns their paths."""
    return save_all(build_basin_figures(path, diff), out_dir, fmt, dpi)


def is_basin_file(fh: h5py.File) -> bool:
    return fh.attrs.get("kind") == "basin"


__all__ = ["MAX_SLICES", "basin_figures", "build_basin_figures", "is_basin_file"]
