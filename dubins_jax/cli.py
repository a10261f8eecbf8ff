"""Command line: `dubins-jax reproduce | study | sweep | plan | bench | plot` (also `python -m dubins_jax`).

Bad input (a flag, a config file or value, a grid, an output path) is reported as one
line naming the field, the value and what is allowed, with exit status 2, before any
work starts and before any file is written.

On a CPU the commands use every core: unless XLA_FLAGS already sets it, they ask XLA
for one host device per core, and the sample axis is sharded over them.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from .config import ConfigError, from_dict, load_toml, with_overrides


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line and exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _int_arg(name, minimum):
    def conv(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} = {text!r}: must be an integer ≥ {minimum}") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"{name} = {v}: must be an integer ≥ {minimum}")
        return v
    return conv


def _figure_args(p):
    p.add_argument("--format", default="png", choices=("png", "pdf", "svg"), help="figure file format (default png)")
    p.add_argument("--dpi", type=_int_arg("--dpi", 10), default=110, help="figure resolution, dots per inch (default 110)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="dubins-jax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def common(p):
        p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                       help="override a config key, e.g. --set vehicle.turn_radius=1.5 (a TOML value)")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")

    rep = sub.add_parser("reproduce", help="the paper's Section VI as a batched study")
    rep.add_argument("--out", default="runs/paper", help="output folder (default runs/paper)")
    rep.add_argument("--samples", type=_int_arg("--samples", 1), default=4096,
                     help="disturbed starts (default 4096)")
    rep.add_argument("--seed", type=_int_arg("--seed", 0), default=0, help="root seed (default 0)")
    _figure_args(rep)
    common(rep)

    st = sub.add_parser("study", help="one Monte-Carlo study from a TOML config")
    st.add_argument("config", help="TOML file")
    st.add_argument("--out", help="results file (default runs/<config name>.h5)")
    st.add_argument("--chunk", type=_int_arg("--chunk", 1), help="samples per batch")
    st.add_argument("--keep-trajectories", type=_int_arg("--keep-trajectories", 0), default=0,
                    metavar="K", help="also store K full trajectories per controller")
    st.add_argument("--force", action="store_true", help="replace an output made from another config")
    common(st)

    sw = sub.add_parser("sweep", help="a Cartesian grid of studies, resumable")
    sw.add_argument("config", help="TOML file (may hold a [grid] table)")
    sw.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                    help="a grid axis, e.g. --grid vehicle.turn_radius=0.5,1,2")
    sw.add_argument("--out", help="results file (default runs/<config name>.h5)")
    sw.add_argument("--chunk", type=_int_arg("--chunk", 1), help="samples per batch")
    sw.add_argument("--force", action="store_true",
                    help="recompute from scratch: replace the output and discard unfinished work")
    common(sw)

    pn = sub.add_parser("plan", help="plan minimum-time joins of C for a file of starts")
    pn.add_argument("--starts", required=True, help=".npy array (B, 3) or .csv with columns x, y, theta")
    pn.add_argument("--method", default="shooting", choices=("shooting", "exact", "dense"))
    pn.add_argument("--turn-radius", type=float, default=2.0, help="r (default 2)")
    pn.add_argument("--orbit-radius", type=float, default=2.0, help="R (default 2)")
    pn.add_argument("--center", default="0,0", help="x,y of the orbit centre (default 0,0)")
    pn.add_argument("--speed", type=float, default=1.0, help="v (default 1)")
    pn.add_argument("--dt", type=float, default=0.05, help="grid step of the output (default 0.05)")
    pn.add_argument("--out", required=True, help="results file (.h5)")

    bn = sub.add_parser("bench", help="benchmarks, ratios measured side by side")
    bn.add_argument("what", nargs="?", default="rollouts", choices=("rollouts", "planner"),
                    help="rollouts (default): closed-loop steps/s against NumPy, Numba and fused XLA; "
                         "planner: plans/s and optimality gap against IPOPT")
    bn.add_argument("--samples", type=_int_arg("--samples", 1), default=65536,
                    help="rollouts: starts per batch (default 65536)")
    bn.add_argument("--steps", type=_int_arg("--steps", 1), default=1000,
                    help="rollouts: steps per rollout (default 1000)")
    bn.add_argument("--repeats", type=_int_arg("--repeats", 1), default=3,
                    help="rollouts: timed runs per measurement, the median is reported (default 3)")
    bn.add_argument("--no-fused", action="store_true",
                    help="rollouts: skip xla_fused_clf (it holds all samples x steps elements at once)")
    bn.add_argument("--starts", type=_int_arg("--starts", 1), default=1024,
                    help="planner: random starts (default 1024)")
    bn.add_argument("--nlp-starts", type=_int_arg("--nlp-starts", 1),
                    help="how many of them the NLP solves (default: all)")
    bn.add_argument("--turn-radius", type=float, default=2.0)
    bn.add_argument("--orbit-radius", type=float, default=2.0)
    bn.add_argument("--seed", type=_int_arg("--seed", 0), default=0)
    bn.add_argument("--json", action="store_true", help="print one JSON object")

    pl = sub.add_parser("plot", help="figures from a results file")
    pl.add_argument("file", help="a results file written by reproduce, study or sweep")
    pl.add_argument("--out", help="output folder (default: next to the file, <name>_figures)")
    _figure_args(pl)
    return parser


def _fail(message: str) -> int:
    print(f"dubins-jax: error: {message}", file=sys.stderr)
    return 2


class _Refused(Exception):
    pass


def _use_all_cores():
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        n = os.cpu_count() or 1
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()


def _load_config(args, allow_grid=False):
    loaded = load_toml(args.config, allow_grid=allow_grid)
    cfg, grid = loaded if allow_grid else (loaded, None)
    return with_overrides(cfg, args.overrides), grid


def _output_path(args) -> Path:
    if args.out:
        out = Path(args.out)
        if not out.parent.exists():
            raise _Refused(f"--out = {args.out!r}: folder {str(out.parent)!r} does not exist")
    else:
        out = Path("runs") / (Path(args.config).stem + ".h5")
    if out.exists() and out.is_dir():
        raise _Refused(f"--out = {str(out)!r}: is a folder, expected a .h5 file path")
    return out


def _identity_of(path: Path):
    import h5py
    try:
        with h5py.File(path, "r") as fh:
            return fh.attrs.get("identity", fh.attrs.get("config"))
    except OSError:
        return None


def _check_existing(out: Path, identity: str, force: bool) -> bool:
    """Refuse to replace a file made from something else; True if `out` is already this."""
    if not out.exists():
        return False
    old = _identity_of(out)
    if old == identity:
        return True
    if not force:
        what = "is not a dubins-jax results file" if old is None else "was made from a different config"
        raise _Refused(f"--out = {str(out)!r}: exists and {what}; pass --force to replace it")
    return False


def _bar(total, disable, desc):
    from tqdm import tqdm
    return tqdm(total=total, unit="sample", desc=desc, disable=disable, dynamic_ncols=True,
                smoothing=0.1)


# ---------------------------------------------------------------- reproduce

def cmd_reproduce(args) -> int:
    cfg = with_overrides(from_dict({"samples": args.samples, "seed": args.seed}), args.overrides)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise _Refused(f"--out = {str(out)!r}: exists and is not a folder")

    from .figures import paper_figures
    from .paper import format_table, run_paper
    from .results import atomic_h5, write_arrays, write_provenance

    t0 = time.perf_counter()
    bar = _bar(cfg.samples, args.no_progress, "planning")
    stages = {"plan": "nominal runs", "nominal": "alternate starts", "alternates": "disturbed starts",
              "samples": "disturbed starts"}

    def progress(stage, n):
        bar.set_description(stages[stage])
        bar.update(n)

    res = run_paper(cfg, progress)
    bar.close()
    out.mkdir(parents=True, exist_ok=True)
    h5 = out / "paper.h5"
    with atomic_h5(h5) as fh:
        write_provenance(fh, cfg.to_json(), cfg.seed)
        write_arrays(fh.create_group("plan"), res.plan, res.plan_attrs)
        for c in cfg.controllers:
            write_arrays(fh.create_group(c), res.disturbed[c], res.summaries[c])
            write_arrays(fh.create_group(f"nominal/{c}"), res.nominal[c])
            write_arrays(fh.create_group(f"alternates/{c}"), res.alternates[c])
    figs = paper_figures(h5, out, fmt=args.format, dpi=args.dpi)
    print(f"plan: time to orbit {res.plan_attrs['time_to_orbit']:.4f} s "
          f"(exact minimum 8.6895 for the paper's start), converged={res.plan_attrs['converged']}")
    print(f"{cfg.samples} disturbed starts, start sigma {list(cfg.disturbance.start_sigma)}, "
          f"horizon {cfg.horizon} s, dt {cfg.dt}, delta {cfg.delta}")
    print(format_table(res.summaries))
    print(f"wrote {h5} and {len(figs)} figures in {time.perf_counter() - t0:.1f} s")
    return 0


# ---------------------------------------------------------------- study

def _run_study_into(fh, cfg, bar, keep_trajectories=0, plan=None, plan_steps=None, chunk=None):
    """Plan (unless given), then stream the study's chunks into `fh` (None: compute only)."""
    from .disturbances import study_keys
    from .paper import plan_record
    from .results import write_study
    from .study import iter_chunks, nominal_plan

    plan = plan if plan is not None else nominal_plan(cfg, n_steps=plan_steps)
    arrays, attrs = plan_record(plan, cfg.dt, cfg.planner.method)
    chunks = iter_chunks(cfg, plan.reference(), study_keys(cfg.seed), chunk=chunk,
                         keep_trajectories=keep_trajectories)
    if fh is None:
        for ch in chunks:
            bar.update(ch.n)
        return None
    return write_study(fh, cfg.to_json(), cfg.seed, arrays, attrs, chunks, cfg.controllers,
                       cfg.samples, cfg.n_steps, keep_trajectories, progress=bar.update)


def cmd_study(args) -> int:
    cfg, _ = _load_config(args)
    if args.keep_trajectories > cfg.samples:
        raise _Refused(f"--keep-trajectories = {args.keep_trajectories}: must be ≤ samples = {cfg.samples}")
    out = _output_path(args)
    _check_existing(out, cfg.to_json(), args.force)

    from .devices import initialize_distributed, is_writer
    from .paper import format_table
    from .results import atomic_h5

    initialize_distributed()
    t0 = time.perf_counter()
    bar = _bar(cfg.samples, args.no_progress or not is_writer(), "study")
    if not is_writer():
        _run_study_into(None, cfg, bar, chunk=args.chunk)
        return 0
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_h5(out) as fh:
        summaries = _run_study_into(fh, cfg, bar, args.keep_trajectories, chunk=args.chunk)
    bar.close()
    print(format_table(summaries))
    print(f"wrote {out} ({cfg.samples} samples × {len(cfg.controllers)} controllers × "
          f"{cfg.n_steps} steps) in {time.perf_counter() - t0:.1f} s")
    return 0


# ---------------------------------------------------------------- sweep

def cmd_sweep(args) -> int:
    from .sweep import cell_configs, make_grid, sweep_identity, WorkDir

    base, file_grid = _load_config(args, allow_grid=True)
    grid = make_grid(file_grid, args.grid)
    configs = cell_configs(base, grid)
    out = _output_path(args)
    identity = sweep_identity(base, grid)
    if _check_existing(out, identity, args.force) and not args.force:
        print(f"{out} is already complete for this sweep; nothing to do (--force recomputes it)")
        return 0
    work = WorkDir.for_output(out)
    old = work.identity()
    if old is not None and old != identity and not args.force:
        raise _Refused(f"--out = {str(out)!r}: unfinished work of a different sweep is in "
                       f"{str(work.path)!r}; pass --force to discard it")
    if args.force:
        work.remove()

    import h5py
    import numpy as np

    from .devices import from_writer, initialize_distributed, is_writer
    from .provenance import describe_sweep
    from .results import atomic_h5, write_provenance
    from .study import nominal_plan, reference_steps
    from .sweep import read_cell_summaries, summary_table

    initialize_distributed()
    writer = is_writer()
    if writer:
        out.parent.mkdir(parents=True, exist_ok=True)
        work.start(identity)
    n_cells = len(configs)
    finished = np.zeros(n_cells, bool)
    finished[work.done(n_cells) if writer else []] = True
    done = set(np.nonzero(from_writer(finished))[0].tolist())
    t0 = time.perf_counter()
    total = sum(c.samples for c in configs)
    bar = _bar(total, args.no_progress or not writer, f"sweep ({len(done)}/{n_cells} cells done)")
    bar.update(sum(configs[i].samples for i in done))
    # One reference length for the whole sweep, so that plans of equal cells are equal.
    max_k = max(c.tracker.lookahead for c in configs)
    plans = {}
    for i, cfg in enumerate(configs):
        if i in done:
            continue
        plan_key = json.dumps([cfg.to_dict()[k] for k in ("vehicle", "orbit", "start", "planner")]
                              + [cfg.dt, cfg.horizon, cfg.tracker.window])
        if plan_key not in plans:
            plans[plan_key] = nominal_plan(cfg, n_steps=reference_steps(cfg, max_k))
        bar.set_description(f"sweep cell {i + 1}/{n_cells}")
        if writer:
            with atomic_h5(work.cell_path(i)) as fh:
                _run_study_into(fh, cfg, bar, plan=plans[plan_key], chunk=args.chunk)
        else:
            _run_study_into(None, cfg, bar, plan=plans[plan_key], chunk=args.chunk)
    bar.close()
    if not writer:
        return 0

    cells = grid.cells()
    summaries = [read_cell_summaries(work.cell_path(i), configs[i].controllers) for i in range(n_cells)]
    with atomic_h5(out) as fh:
        write_provenance(fh, base.to_json(), base.seed)
        fh.attrs["grid"] = grid.to_json()
        fh.attrs["identity"] = identity
        for i in range(n_cells):
            g = fh.create_group(f"cells/{i}")
            with h5py.File(work.cell_path(i), "r") as src:
                for name in src:
                    src.copy(src[name], g, name=name)
                g.attrs["config"] = src.attrs["config"]
            for k, v in cells[i].items():
                g.attrs[k] = v
        fh.create_dataset("summary", data=summary_table(grid, summaries))
        describe_sweep(fh, grid.keys, grid.values)
    work.remove()
    print(_sweep_table(grid, cells, summaries))
    print(f"wrote {out} ({n_cells} cells) in {time.perf_counter() - t0:.1f} s")
    return 0


def _sweep_table(grid, cells, summaries) -> str:
    keys = list(grid.keys)
    head = "".join(f"{k:>22}" for k in keys) + f"{'controller':>12}{'captured':>10}{'t_reach med':>13}" \
        f"{'cost med':>10}{'err med':>10}{'lag med':>10}"
    lines = [head, "-" * len(head)]
    for cell, summ in zip(cells, summaries):
        for c, s in summ.items():
            lines.append("".join(f"{str(cell[k]):>22}" for k in keys) + f"{c:>12}"
                         f"{s['captured_rate']:>10.1%}{s['t_reach_median']:>13.2f}"
                         f"{s['control_cost_median']:>10.3f}{s['final_error_median']:>10.3f}"
                         f"{s['lag_median']:>10.3f}")
    return "\n".join(lines)


# ---------------------------------------------------------------- plot

def cmd_plot(args) -> int:
    import h5py
    path = Path(args.file)
    try:
        with h5py.File(path, "r") as fh:
            if "config" not in fh.attrs:
                raise _Refused(f"FILE = {args.file!r}: not a dubins-jax results file (no config attribute)")
    except OSError:
        raise _Refused(f"FILE = {args.file!r}: cannot be read as an HDF5 file") from None
    out = Path(args.out) if args.out else path.with_name(path.stem + "_figures")
    if out.exists() and not out.is_dir():
        raise _Refused(f"--out = {str(out)!r}: exists and is not a folder")
    from .figures import plot_file
    out.mkdir(parents=True, exist_ok=True)
    written = plot_file(path, out, args.format, args.dpi)
    print(f"wrote {len(written)} figures to {out}")
    return 0


# ---------------------------------------------------------------- plan

def _read_starts(text: str):
    import numpy as np
    path = Path(text)
    try:
        if path.suffix == ".npy":
            arr = np.load(path, allow_pickle=False)
        elif path.suffix == ".csv":
            import csv
            with open(path, newline="") as fh:
                rows = list(csv.DictReader(fh))
            if not rows or not {"x", "y", "theta"} <= set(rows[0]):
                raise _Refused(f"--starts = {text!r}: a .csv needs a header with columns x, y, theta")
            arr = np.array([[float(r["x"]), float(r["y"]), float(r["theta"])] for r in rows])
        else:
            raise _Refused(f"--starts = {text!r}: must be a .npy or .csv file")
    except (OSError, ValueError) as err:
        raise _Refused(f"--starts = {text!r}: cannot be read ({err})") from None
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise _Refused(f"--starts = {text!r}: shape {arr.shape}, expected (B, 3) with B ≥ 1")
    if not np.all(np.isfinite(arr)):
        raise _Refused(f"--starts = {text!r}: contains non-finite values")
    return arr.astype(np.float32)


def _positive(name, value):
    import math
    if not (value > 0 and math.isfinite(value)):
        raise _Refused(f"{name} = {value}: must be a finite number > 0")


def cmd_plan(args) -> int:
    import math
    for name, value in (("--turn-radius", args.turn_radius), ("--orbit-radius", args.orbit_radius),
                        ("--speed", args.speed), ("--dt", args.dt)):
        _positive(name, value)
    try:
        center = tuple(float(v) for v in args.center.split(","))
    except ValueError:
        center = ()
    if len(center) != 2 or not all(math.isfinite(c) for c in center):
        raise _Refused(f"--center = {args.center!r}: expected two finite numbers x,y")
    out = Path(args.out)
    if not out.parent.exists():
        raise _Refused(f"--out = {args.out!r}: folder {str(out.parent)!r} does not exist")
    starts = _read_starts(args.starts)

    import jax
    import jax.numpy as jnp
    import numpy as np

    from .devices import gather, shard_samples
    from .dynamics import Vehicle
    from .frames import Orbit
    from .planning import WORDS, PlannerOptions, exact_join_batch, plan_batch
    from .results import atomic_h5, write_arrays, write_provenance

    vehicle = Vehicle(args.speed, args.turn_radius)
    orbit = Orbit(center, args.orbit_radius)
    t0 = time.perf_counter()
    exact = exact_join_batch(jnp.asarray(starts), vehicle, orbit, 720, 48)
    exact_t = np.asarray(exact.time)
    # Grid long enough for the slowest plan: 1.5× its exact time, plus 2 s on C.
    n_steps = int(math.ceil((1.5 * float(np.max(exact_t)) + 2.0) / args.dt))
    b = starts.shape[0]
    pad = -b % jax.device_count()
    x0s = shard_samples(np.concatenate([starts, np.repeat(starts[-1:], pad, axis=0)]))
    p = plan_batch(x0s, vehicle, orbit, args.dt, n_steps, PlannerOptions(method=args.method))
    p = jax.tree_util.tree_map(lambda a: gather(a)[:b], p)
    seconds = time.perf_counter() - t0
    gap = (np.asarray(p.time_to_orbit) - exact_t) / exact_t
    config = {"method": args.method, "vehicle": {"speed": args.speed, "turn_radius": args.turn_radius},
              "orbit": {"center": list(center), "radius": args.orbit_radius}, "dt": args.dt,
              "starts": str(args.starts)}
    iters = np.full(b, p.loss_history.shape[-1], np.int32)
    with atomic_h5(out) as fh:
        write_provenance(fh, json.dumps(config, sort_keys=True), 0)
        write_arrays(fh.create_group("plan"), {
            "x0": starts, "controls": p.controls, "states": p.states, "time_to_orbit": p.time_to_orbit,
            "join_index": p.join_index, "final_loss": p.final_loss, "iterations": iters,
            "converged": p.converged, "knots_controls": p.knots_controls,
            "knots_durations": p.knots_durations,
            "word": np.array([WORDS[w].encode() if w >= 0 else b"" for w in np.asarray(p.word)]),
            "exact_time": exact_t, "gap": gap}, {"dt": args.dt, "method": args.method})
    print(f"planned {b} starts with {args.method} in {seconds:.1f} s: converged {np.mean(p.converged):.1%}, "
          f"gap to the exact time median {np.median(gap):.3%}, p95 {np.quantile(gap, 0.95):.3%}; wrote {out}")
    return 0


# ---------------------------------------------------------------- bench

def cmd_bench(args) -> int:
    if args.what == "rollouts":
        from .bench import bench_rollouts, format_rollouts
        say = None if args.json else (lambda msg: print(f"  measuring {msg} ...", file=sys.stderr, flush=True))
        report = bench_rollouts(args.samples, args.steps, args.repeats, fused=not args.no_fused,
                                progress=say)
        print(json.dumps(report, indent=1) if args.json else format_rollouts(report))
        return 0
    _positive("--turn-radius", args.turn_radius)
    _positive("--orbit-radius", args.orbit_radius)
    from .bench import bench_planner, format_planner
    report = bench_planner(args.starts, args.nlp_starts, args.turn_radius, args.orbit_radius, args.seed)
    print(json.dumps(report, indent=1) if args.json else format_planner(report))
    return 0


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    _use_all_cores()
    from .provenance import record_command_line
    record_command_line(["dubins-jax", *(sys.argv[1:] if argv is None else argv)])
    try:
        return {"reproduce": cmd_reproduce, "study": cmd_study, "sweep": cmd_sweep, "plan": cmd_plan,
                "bench": cmd_bench, "plot": cmd_plot}[args.command](args)
    except (ConfigError, _Refused) as err:
        return _fail(str(err))


if __name__ == "__main__":
    sys.exit(main())
