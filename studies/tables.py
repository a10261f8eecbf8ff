"""Print the README's study tables from the results files (run after the sweeps).

python studies/tables.py runs
"""

import sys
from pathlib import Path

import h5py
import numpy as np


def load(path):
    with h5py.File(path) as fh:
        t = fh["summary"][()]
    return t


def col(t, k):
    return np.array([v.decode() if isinstance(v, bytes) else v for v in t[k]])


def fmt(v):
    return f"{v:g}" if isinstance(v, (float, np.floating)) else str(v)


def table(t, row_key, rows, col_key, cols, metric, pct=True, extra=None, mask=None):
    mask = np.ones(len(t), bool) if mask is None else mask
    head = f"| {row_key} \\ {col_key} | " + " | ".join(fmt(c) for c in cols) + " |"
    out = [head, "|" + " --- |" * (len(cols) + 1)]
    for r in rows:
        cells = []
        for c in cols:
            m = mask & (col(t, row_key) == r) & (col(t, col_key) == c)
            v = t[metric][m][0]
            s = f"{v:.1%}" if pct else f"{v:.3f}"
            if extra:
                s += f" ({t[extra][m][0]:.1f} s)"
            cells.append(s)
        out.append(f"| {fmt(r)} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def main(folder):
    folder = Path(folder)
    a = load(folder / "a_disturbance.h5")
    scales = list(dict.fromkeys(col(a, "disturbance.scale")))
    print(
        "(a) captured rate\n"
        + table(
            a, "controller", ["clf", "open_loop", "mclf", "mclf_paper"], "disturbance.scale", scales, "captured_rate"
        )
    )
    print(
        "(a) median lag\n"
        + table(
            a, "controller", ["open_loop", "mclf", "mclf_paper"], "disturbance.scale", scales, "lag_median", pct=False
        )
    )
    b = load(folder / "b_radius_lookahead.h5")
    rs = list(dict.fromkeys(col(b, "vehicle.turn_radius")))
    ks = list(dict.fromkeys(col(b, "tracker.lookahead")))
    for c in ("open_loop", "mclf", "mclf_paper"):
        m = col(b, "controller") == c
        for metric, pct in (
            ("captured_rate", True),
            ("control_cost_median", False),
            ("final_error_median", False),
            ("lag_median", False),
        ):
            print(
                f"(b) {c} {metric}\n"
                + table(b, "tracker.lookahead", ks, "vehicle.turn_radius", rs, metric, pct, mask=m)
            )
    cc = load(folder / "c_heading_sign.h5")
    sc = list(dict.fromkeys(col(cc, "disturbance.scale")))
    for metric, pct in (("captured_rate", True), ("final_error_median", False)):
        print(
            f"(c) {metric}\n"
            + table(cc, "tracker.heading_sign", ["corrected", "paper"], "disturbance.scale", sc, metric, pct)
        )
    d = load(folder / "d_clf_gains.h5")
    aa = list(dict.fromkeys(col(d, "clf.a")))
    ee = list(dict.fromkeys(col(d, "clf.eps")))
    print(
        "(d) captured (median t_reach)\n"
        + table(d, "clf.a", aa, "clf.eps", ee, "captured_rate", extra="t_reach_median")
    )
    print("(d) final error\n" + table(d, "clf.a", aa, "clf.eps", ee, "final_error_median", pct=False))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "runs")
