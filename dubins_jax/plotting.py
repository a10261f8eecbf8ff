"""What every figure module draws with: matplotlib set up to write files (Agg), a figure saved
through a temporary name, C with position axes in m, and a start's marker.  `figures` and
`rare_events.figures` both import it (neither imports the other for these)."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

FORMATS = ("png", "pdf", "svg")
DEFAULT_DPI = 110
POSITION = ("x (m)", "y (m)")
#: each built-in's colour in every figure
COLORS = {
    "clf": "tab:blue",
    "open_loop": "tab:red",
    "mclf": "tab:green",
    "mclf_paper": "tab:orange",
    "tvlqr": "tab:purple",
    "vector_field": "tab:brown",
    "pure_pursuit": "tab:pink",
    "kanayama_v": "tab:olive",
}


def save_figure(fig, out_dir: Path, name: str, fmt: str = "png", dpi: int = DEFAULT_DPI) -> Path:
    path = out_dir / f"{name}.{fmt}"
    tmp = out_dir / f".{name}.partial-{os.getpid()}.{fmt}"
    try:
        fig.savefig(tmp, format=fmt, dpi=dpi, bbox_inches="tight")
        os.replace(tmp, path)
    except BaseException:  # a full disk or a limit: no partial figure is left behind
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    finally:
        plt.close(fig)
    return path


def save_all(figs: dict, out_dir, fmt: str, dpi: int) -> list:
    if fmt not in FORMATS:
        raise ValueError(f"fmt = {fmt!r}: must be one of {', '.join(FORMATS)}")
    out_dir = Path(out_dir)
    return [save_figure(fig, out_dir, stem, fmt, dpi) for stem, fig in figs.items()]


def orbit_axes(ax, cfg):
    """C as a thin grey dashed circle under everything else, and position labels with units."""
    c, radius = cfg["orbit"]["center"], cfg["orbit"]["radius"]
    phi = np.linspace(0, 2 * np.pi, 400)
    ax.plot(
        c[0] + radius * np.cos(phi), c[1] + radius * np.sin(phi), ls="--", color="0.45", lw=0.9, zorder=1.5, label="C"
    )
    ax.set_aspect("equal")
    ax.set_xlabel(POSITION[0])
    ax.set_ylabel(POSITION[1])
    ax.grid(alpha=0.3)


def draw_start(ax, x0, color="k", label=None):
    """A start x0 = (x, y, θ): a dot and an arrow along its heading."""
    ax.plot(x0[0], x0[1], "o", color=color, ms=4, label=label, zorder=4)
    ax.arrow(
        x0[0],
        x0[1],
        0.8 * np.cos(x0[2]),
        0.8 * np.sin(x0[2]),
        color=color,
        width=0.03,
        length_includes_head=True,
        zorder=4,
    )
