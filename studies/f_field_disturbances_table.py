"""Print study (f)'s README table from the seven results files of f_field_disturbances.sh.

    python studies/f_field_disturbances_table.py runs [captured_rate|final_error_median|...] [--figure FILE.png]

One row per disturbance level (the zero level of each sweep is the same baseline, shown once),
one column per controller.  `--figure` also draws that table as one heat map (from the files
alone, like `dubins-jax plot`).
"""

import sys
from pathlib import Path

import h5py
import numpy as np

SWEEPS = [
    ("measurement", "disturbance.measurement_sigma", "measurement σ = "),
    ("speed", "disturbance.speed_bias", "speed bias "),
    ("turn_radius", "disturbance.turn_radius_bias", "turn-radius bias "),
    ("delay", "disturbance.actuator_delay", "delay (steps of 0.05 s) "),
    ("lag", "disturbance.actuator_tau", "lag τ (s) = "),
    ("wind", "disturbance.wind.sigma", "random wind σ = "),
    ("gusts", "disturbance.wind.gust_sigma", "gusts σ = "),
]


def _s(v):
    return v.decode() if isinstance(v, bytes) else v


def _is_zero(v):
    v = _s(v)
    return v in (0, 0.0) or (isinstance(v, str) and all(float(x) == 0 for x in v.strip("[]").split(",")))


def main(folder, metric="captured_rate", figure=None):
    rows, controllers = [], None
    for name, key, label in SWEEPS:
        path = Path(folder) / f"f_{name}.h5"
        if not path.exists():
            print(f"(missing {path})", file=sys.stderr)
            continue
        with h5py.File(path) as fh:
            t = fh["summary"][()]
        ctrl = [_s(c) for c in t["controller"]]
        controllers = controllers or list(dict.fromkeys(ctrl))
        for level in dict.fromkeys(t[key]):
            if _is_zero(level) and rows:
                continue  # the baseline, already shown
            m = t[key] == level
            vals = {c: v for c, v in zip(np.array(ctrl)[m], t[metric][m])}
            head = (
                "none (start offsets only)"
                if _is_zero(level)
                else f"{label}{_s(level):g}"
                if not isinstance(_s(level), str)
                else f"{label}{_s(level)}"
            )
            rows.append((head, [vals[c] for c in controllers]))
    pct = metric.endswith("_rate")
    print("| disturbance | " + " | ".join(controllers) + " |")
    print("|" + " --- |" * (len(controllers) + 1))
    for head, vals in rows:
        print(f"| {head} | " + " | ".join(f"{v:.1%}" if pct else f"{v:.3f}" for v in vals) + " |")
    if figure:
        _figure(rows, controllers, metric, pct, figure)


def _figure(rows, controllers, metric, pct, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = np.array([v for _, v in rows], float)
    fig, ax = plt.subplots(figsize=(1.1 * len(controllers) + 3.5, 0.38 * len(rows) + 1.6))
    im = ax.imshow(data, cmap="viridis", vmin=0, vmax=1 if pct else None, aspect="auto")
    for (i, j), v in np.ndenumerate(data):
        ax.text(
            j,
            i,
            f"{v:.0%}" if pct else f"{v:.2f}",
            ha="center",
            va="center",
            fontsize=7,
            color="black" if (v > 0.6 if pct else v > np.nanmax(data) * 0.6) else "white",
        )
    ax.set_xticks(range(len(controllers)), controllers, rotation=30, ha="right")
    ax.set_yticks(range(len(rows)), [h for h, _ in rows], fontsize=8)
    ax.set_title(f"{metric.replace('_', ' ')}, one disturbance at a time (study f)")
    fig.colorbar(im, ax=ax, fraction=0.03)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"wrote {path}", file=sys.stderr)


if __name__ == "__main__":
    args = sys.argv[1:]
    fig = None
    if "--figure" in args:
        i = args.index("--figure")
        fig = args[i + 1]
        del args[i : i + 2]
    main(*args, figure=fig)
