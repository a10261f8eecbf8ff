"""Command line: `dubins-jax reproduce | study | sweep | plan | bench | plot` (also `python -m dubins_jax`).

Bad input (a flag, a config file or value, a grid, an output path) is reported as one
line naming the field, the value and what is allowed, with exit status 2, before any
work starts and before any file is written.  No command writes over a file it did not
create unless --force, nor over one of its inputs; a run holds its output's lock, so a
second run on the same output refuses at once (exit 2; `sweep --cells` jobs share the
lock, see `sweep`); a write error is one line (exit
1) with the partial file removed; Ctrl-C or SIGTERM says what was kept (exit 130 / 143).
See README "Reliability".

On a CPU the commands use every core: unless XLA_FLAGS already sets it, they ask XLA
for one host device per core, and the sample axis is sharded over them.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

from .config import ConfigError, from_dict, load_toml, merge, overrides_dict


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line and exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


class _TopParser(_Parser):
    """The top-level parser: a bare `dubins-jax` prints the version and the commands (exit 0)."""

    def parse_args(self, args=None, namespace=None):
        if not (sys.argv[1:] if args is None else list(args)):
            self._print_message(f"{self.prog} {_version()}\n\n{self.format_help()}", sys.stdout)
            self.exit(0)
        return super().parse_args(args, namespace)


def _version() -> str:
    from . import __version__
    return __version__


def _int_arg(name, minimum, maximum=None):
    allowed = f"≥ {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"

    def conv(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} = {text!r}: must be an integer {allowed}") from None
        if v < minimum or (maximum is not None and v > maximum):
            raise argparse.ArgumentTypeError(f"{name} = {v}: must be an integer {allowed}")
        return v
    return conv


# The default is study.DEFAULT_CHUNK (a test keeps the two equal); importing it here would
# import jax just to print the help.
_CHUNK_HELP = ("samples per batch (default 16384, or all samples if fewer), rounded up to a multiple "
               "of the device count; a speed and memory knob only, results do not depend on it")


def _cells_arg(text):
    from .sweep import parse_cells
    try:
        return parse_cells(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


_PROCESS_VARS = {"coordinator": "DUBINS_JAX_COORDINATOR", "num_processes": "DUBINS_JAX_NUM_PROCESSES",
                 "process_id": "DUBINS_JAX_PROCESS_ID"}


def _process_args(p):
    p.add_argument("--coordinator", metavar="HOST:PORT",
                   help="run as one of several processes (jax.distributed): the address of process 0, "
                        "which alone writes (also $DUBINS_JAX_COORDINATOR)")
    p.add_argument("--num-processes", metavar="N", help="the number of processes (also $DUBINS_JAX_NUM_PROCESSES)")
    p.add_argument("--process-id", metavar="I", help="this process's id in [0, N) (also $DUBINS_JAX_PROCESS_ID)")


def _processes(args):
    """(coordinator, N, I) of a multi-process run, from the flags or else the environment,
    checked; None when neither names any."""
    given = {}
    for field, var in _PROCESS_VARS.items():
        flag = "--" + field.replace("_", "-")
        value = getattr(args, field, None)
        if value is not None:
            given[field] = (flag, value)
        elif os.environ.get(var):
            given[field] = (f"${var}", os.environ[var])
    if not given:
        return None
    missing = [("--" + f.replace("_", "-")) for f in _PROCESS_VARS if f not in given]
    if missing:
        raise _Refused(f"{', '.join(missing)}: missing; --coordinator, --num-processes and --process-id (or "
                       "$DUBINS_JAX_COORDINATOR, $DUBINS_JAX_NUM_PROCESSES, $DUBINS_JAX_PROCESS_ID) go together")
    (cf, coordinator), (nf, n), (pf, i) = given["coordinator"], given["num_processes"], given["process_id"]
    host, _, port = coordinator.rpartition(":")
    if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise _Refused(f"{cf} = {coordinator!r}: expected HOST:PORT with a port in [1, 65535], e.g. node01:12345")
    if not n.strip().isdigit() or not 1 <= int(n) <= 4096:
        raise _Refused(f"{nf} = {n!r}: must be an integer in [1, 4096]")
    if not i.strip().isdigit() or int(i) >= int(n):
        raise _Refused(f"{pf} = {i!r}: must be an integer in [0, N - 1] = [0, {int(n) - 1}]")
    return coordinator, int(n), int(i)


def _figure_args(p):
    p.add_argument("--format", default="png", choices=("png", "pdf", "svg"), help="figure file format (default png)")
    p.add_argument("--dpi", type=_int_arg("--dpi", 10), default=110, help="figure resolution, dots per inch (default 110)")


def build_parser() -> argparse.ArgumentParser:
    parser = _TopParser(prog="dubins-jax", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser,
                                title="commands", metavar="COMMAND")

    def common(p):
        p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                       help="override a config key with a TOML value; repeat it for several keys, "
                            "e.g. --set vehicle.turn_radius=1.5 --set samples=1000")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")

    rep = sub.add_parser("reproduce", help="the paper's Section VI as a batched study")
    rep.add_argument("--out", default="runs/paper", help="output folder (default runs/paper)")
    rep.add_argument("--samples", type=_int_arg("--samples", 1), default=4096,
                     help="disturbed starts (default 4096)")
    rep.add_argument("--seed", type=_int_arg("--seed", 0, 2**32 - 1), default=0, help="root seed (default 0)")
    rep.add_argument("--force", action="store_true", help="write into a folder that already holds files")
    _figure_args(rep)
    common(rep)

    st = sub.add_parser("study", help="one Monte-Carlo study from a TOML config")
    st.add_argument("config", help="TOML file")
    st.add_argument("--out", help="results file (default runs/<config name>.h5)")
    st.add_argument("--chunk", type=_int_arg("--chunk", 1), help=_CHUNK_HELP)
    st.add_argument("--keep-trajectories", type=_int_arg("--keep-trajectories", 0), default=0,
                    metavar="K", help="also store K full trajectories per controller")
    st.add_argument("--force", action="store_true", help="replace an output made from another config")
    _process_args(st)
    common(st)

    sw = sub.add_parser("sweep", help="a Cartesian grid of studies, resumable")
    sw.add_argument("config", help="TOML file (may hold a [grid] table)")
    sw.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                    help="a grid axis; repeat it for several axes, "
                         "e.g. --grid vehicle.turn_radius=0.5,1,2 --grid tracker.lookahead=0,5")
    sw.add_argument("--out", help="results file (default runs/<config name>.h5)")
    sw.add_argument("--chunk", type=_int_arg("--chunk", 1), help=_CHUNK_HELP)
    sw.add_argument("--force", action="store_true",
                    help="recompute from scratch: replace the output and discard unfinished work")
    sw.add_argument("--cells", type=_cells_arg, metavar="I/N",
                    help="one of N independent jobs (e.g. a SLURM array task): compute only the cells k "
                         "(from 0) with k mod N = I into the shared work folder, and do not assemble; a plain "
                         "sweep then assembles them (and computes any still missing)")
    _process_args(sw)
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
    pn.add_argument("--force", action="store_true", help="replace an existing --out file")

    bn = sub.add_parser("bench", help="benchmarks, ratios measured side by side")
    bn.add_argument("what", nargs="?", default="rollouts", choices=("rollouts", "planner", "tune", "rare"),
                    help="rollouts (default): closed-loop steps/s against NumPy, Numba and fused XLA; "
                         "planner: plans/s and optimality gap against IPOPT; tune: tuned gains against "
                         "the defaults, random search and a grid (--seed; fixed sizes); rare: failure "
                         "probabilities near 1e-6 by is, ce, subset against plain Monte Carlo (--seed)")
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
    bn.add_argument("--seed", type=_int_arg("--seed", 0, 2**32 - 1), default=0)
    bn.add_argument("--command-starts", default="1,1024", metavar="N,N,...",
                    help="planner: also time the whole plan command, cold and warm cache, on these "
                         "numbers of starts (default 1,1024; 'none' skips it)")
    bn.add_argument("--json", action="store_true", help="print one JSON object")

    pl = sub.add_parser("plot", help="figures from a results file")
    pl.add_argument("file", help="a results file written by reproduce, study or sweep")
    pl.add_argument("--out", help="output folder (default: next to the file, <name>_figures)")
    pl.add_argument("--force", action="store_true", help="write into a folder that already holds files")
    _figure_args(pl)
    from .tune.command import add_parser as add_tune  # the command's flags live with it
    add_tune(sub, common)
    from .rare_events.commands import add_parsers as add_rare  # falsify, failure
    add_rare(sub, common)
    for p in sub.choices.values():
        _cache_args(p)
    return parser


def _fail(message: str, code: int = 2) -> int:
    print(f"dubins-jax: error: {message}", file=sys.stderr)
    return code


class _Refused(Exception):
    pass


# What an interrupt leaves behind, kept up to date by the running command; and the locks
# and clean-ups of this run, released by `main` whatever happens.
_STATE = {"kept": "nothing was written"}
_STACK = contextlib.ExitStack()


def _kept(message: str) -> None:
    _STATE["kept"] = message


def _use_all_cores():
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        n = os.cpu_count() or 1
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()


def _load_config(args, allow_grid=False):
    # Every --set first, then one validation of the whole config (a sweep validates each
    # cell instead of its base: a grid value may be what makes the base valid).
    loaded = load_toml(args.config, allow_grid=allow_grid, overrides=args.overrides, check=not allow_grid)
    cfg, grid = loaded if allow_grid else (loaded, None)
    return cfg, grid


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _writable_folder(folder: Path, flag: str, value) -> None:
    """Refuse unless `folder` is an existing folder this process can create files in
    (probed with a real file: /proc, read-only mounts and full quotas fail here)."""
    if not folder.exists():
        raise _Refused(f"{flag} = {str(value)!r}: folder {str(folder)!r} does not exist")
    if not folder.is_dir():
        raise _Refused(f"{flag} = {str(value)!r}: {str(folder)!r} is a file, not a folder")
    probe = folder / f".dubins-jax-probe-{os.getpid()}"
    try:
        with open(probe, "wb") as fh:
            fh.write(b"0")
    except OSError as err:
        raise _Refused(f"{flag} = {str(value)!r}: cannot create files in {str(folder)!r} "
                       f"({err.strerror or err})") from None
    finally:
        with contextlib.suppress(OSError):
            probe.unlink()


def _output_path(args, inputs=()) -> Path:
    """The --out file of study and sweep (default runs/<config name>.h5), checked; a missing
    folder is created later (`_make_folder`), as `reproduce` does, so only the nearest folder
    that exists must be writable here."""
    if args.out:
        out = Path(args.out)
        parent = out.parent
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        _writable_folder(parent, "--out", args.out)
    else:
        out = Path("runs") / (Path(args.config).stem + ".h5")
        if out.parent.exists():
            _writable_folder(out.parent, "--out", out)
    if out.exists() and out.is_dir():
        raise _Refused(f"--out = {str(out)!r}: is a folder, expected a .h5 file path")
    _not_an_input(out, inputs)
    if out.exists() and not os.access(out, os.W_OK):
        raise _Refused(f"--out = {str(out)!r}: exists and cannot be replaced (read-only or immutable)")
    return out


def _not_an_input(out: Path, inputs) -> None:
    for flag, path in inputs:
        if _same_file(out, Path(path)) or Path(os.path.abspath(out)) == Path(os.path.abspath(path)):
            raise _Refused(f"--out = {str(out)!r}: is this run's input {flag}; refusing to write over it")


def _folder_output(out: Path, force: bool, flag: str = "--out") -> None:
    """Checks of an output folder (reproduce, plot): not a file, creatable, and empty unless --force."""
    if out.exists() and not out.is_dir():
        raise _Refused(f"{flag} = {str(out)!r}: exists and is not a folder")
    parent = out.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    _writable_folder(parent, flag, out)
    if out.exists():
        _writable_folder(out, flag, out)
        if any(out.iterdir()) and not force:
            raise _Refused(f"{flag} = {str(out)!r}: folder already holds files; pass --force to write "
                           "into it (files of the same names are replaced)")


def _lock(out: Path, shared: bool = False) -> None:
    """Hold the output's lock until this run ends (see `results.output_lock`; `shared` for
    `sweep --cells` jobs, which must not refuse each other)."""
    from .results import OutputBusy, output_lock
    held = _STATE.setdefault("locked", set())
    if os.path.abspath(out) in held:
        return
    try:
        _STACK.enter_context(output_lock(out, shared=shared))
    except OutputBusy as err:
        raise _Refused(str(err)) from None
    held.add(os.path.abspath(out))


def _make_folder(out: Path) -> None:
    """Create `out` (and missing parents); the folders this run created are removed again
    if it fails."""
    missing = []
    p = out
    while not p.exists():
        missing.append(p)
        p = p.parent
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise _Refused(f"--out = {str(out)!r}: cannot create the folder ({err.strerror or err})") from None

    def undo():
        for q in missing:  # innermost first; only while empty
            with contextlib.suppress(OSError):
                q.rmdir()
    _STACK.callback(_if_failed, undo)


def _if_failed(fn):
    if _STATE.get("failed", True):
        fn()


def _bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024


def _check_resources(folder: Path, disk: int, memory: int, what: str) -> None:
    """Refuse, before any work, a run whose results would not fit the free disk space, the
    file-size limit (ulimit -f) or the available memory."""
    from .results import available_memory, free_space
    free, limit = free_space(folder)
    if disk > free:
        raise _Refused(f"{what}: the results need about {_bytes(disk)} but only {_bytes(free)} is free "
                       f"in {str(folder)!r}")
    if limit is not None and disk > limit:
        raise _Refused(f"{what}: the results need about {_bytes(disk)} but the file-size limit "
                       f"(ulimit -f) is {_bytes(limit)}")
    avail = available_memory()
    if avail is not None and memory > avail:
        raise _Refused(f"{what}: the run needs about {_bytes(memory)} of memory but only "
                       f"{_bytes(avail)} is available")


def _study_needs(cfg, keep: int = 0, chunk=None):
    """(disk bytes, memory bytes) of one study: its file, and the per-sample arrays that
    the summaries read back plus one chunk of results and kept trajectories."""
    from .results import study_bytes
    from .study import DEFAULT_CHUNK, reference_steps
    n_c = len(cfg.controllers)
    disk = study_bytes(n_c, cfg.samples, cfg.n_steps, keep, reference_steps(cfg))
    per_chunk = min(chunk or DEFAULT_CHUNK, cfg.samples)
    memory = (cfg.samples * 8 * 9 + per_chunk * n_c * 200
              + keep * n_c * (cfg.n_steps + 1) * 32 + reference_steps(cfg) * 64 + 2**26)
    return disk, memory


def _plan_checked(cfg, plan, label="plan"):
    """Measure the plan against the exact time, print the line, and stop unless it is good
    (or `planner.allow_unconverged`)."""
    from .study import check_plan
    check = check_plan(cfg, plan)
    _report_plan(check, label)
    return check


def _report_plan(check, label="plan"):
    if check.ok:
        print(f"{label}: {check.describe()}", flush=True)
        return
    if not check.allowed:
        raise _Refused(f"{label} from start.nominal did not succeed: {check.describe()}; the run stops "
                       "(set planner.allow_unconverged = true to use it anyway)")
    print(f"{label}: {check.describe()}", flush=True)
    print(f"dubins-jax: warning: {label} failed its check and is used anyway "
          "(planner.allow_unconverged = true)", file=sys.stderr)


def _refuse_existing(out: Path, force: bool, identity=None, flag: str = "--out") -> None:
    """An existing file is replaced only with --force (it was not made by this run), even one
    made from the same config: it may hold what this run would not (kept trajectories)."""
    if out.exists() and not force:
        old = _identity_of(out)
        what = ("is not a dubins-jax results file" if old is None else
                "was made from this same config" if identity is not None and old == identity else
                "was made from a different config" if identity is not None else "holds results")
        raise _Refused(f"{flag} = {str(out)!r}: exists and {what}; pass --force to replace it")


def _identity_of(path: Path):
    import h5py
    try:
        with h5py.File(path, "r") as fh:
            return fh.attrs.get("identity", fh.attrs.get("config"))
    except (OSError, KeyError, ValueError):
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


def _bar(total, disable, desc, unit="sample", initial=0):
    """The progress bar: says "(compiling)" while XLA compiles, and its rate and time left
    leave compilation out (see `progress.Progress`)."""
    from .progress import Progress
    return Progress(total=total, unit=unit, desc=desc, disable=disable, dynamic_ncols=True,
                    unit_scale=unit != "sample", initial=initial)


# ---------------------------------------------------------------- reproduce

def cmd_reproduce(args) -> int:
    cfg = from_dict(merge({"samples": args.samples, "seed": args.seed}, overrides_dict(args.overrides)))
    out = Path(args.out)
    _folder_output(out, args.force)
    disk, memory = _study_needs(cfg, keep=11)
    memory += cfg.samples * len(cfg.controllers) * 48 * 3  # all samples held, as reproduce does
    _make_folder(out.parent)
    _lock(out)
    _folder_output(out, args.force)  # again, now that no other run can write it
    if out.is_dir():
        from .results import remove_stale_partials
        remove_stale_partials(out / "paper.h5")
    _check_resources(out.parent, disk + 64 * 2**20, memory, f"--out = {str(out)!r}")
    _kept(f"nothing was written to {str(out)!r}")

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

    res = run_paper(cfg, progress, on_plan=lambda check: _report_plan(check))
    bar.close()
    _make_folder(out)
    h5 = out / "paper.h5"
    if not h5.exists():
        _STACK.callback(_if_failed, lambda: h5.unlink(missing_ok=True))
    with atomic_h5(h5) as fh:
        write_provenance(fh, cfg.to_json(), cfg.seed)
        write_arrays(fh.create_group("plan"), res.plan, res.plan_attrs)
        for c in cfg.controllers:
            write_arrays(fh.create_group(c), res.disturbed[c], res.summaries[c])
            write_arrays(fh.create_group(f"nominal/{c}"), res.nominal[c])
            write_arrays(fh.create_group(f"alternates/{c}"), res.alternates[c])
    figs = _figures_into(out, lambda tmp: paper_figures(h5, tmp, fmt=args.format, dpi=args.dpi), (h5,))
    print(f"{cfg.samples} disturbed starts, start sigma {list(cfg.disturbance.start_sigma)}, "
          f"horizon {cfg.horizon} s, dt {cfg.dt}, delta {cfg.delta}")
    print(format_table(res.summaries))
    print(f"wrote {h5} and {len(figs)} figures in {time.perf_counter() - t0:.1f} s")
    return 0


# ---------------------------------------------------------------- study

def _run_study_into(fh, cfg, bar, keep_trajectories=0, plan=None, plan_steps=None, chunk=None, check=None):
    """Plan (unless given; checked, see `_plan_checked`), then stream the study's chunks into
    `fh` (None: compute only)."""
    from .disturbances import study_keys
    from .paper import plan_record
    from .results import write_study
    from .study import iter_chunks, nominal_plan

    if plan is None:
        plan = nominal_plan(cfg, n_steps=plan_steps)
        check = _plan_checked(cfg, plan)
    arrays, attrs = plan_record(plan, cfg.dt, cfg.planner.method, check, cfg=cfg)
    chunks = iter_chunks(cfg, plan.reference(), study_keys(cfg.seed), chunk=chunk,
                         keep_trajectories=keep_trajectories)
    bar.clock_from_now()  # the planning above is not in the rate
    if fh is None:
        for ch in chunks:
            bar.update(ch.n)
        return None
    return write_study(fh, cfg.to_json(), cfg.seed, arrays, attrs, chunks, cfg.groups,
                       cfg.samples, cfg.n_steps, keep_trajectories, progress=bar.update)


def cmd_study(args) -> int:
    cfg, _ = _load_config(args)
    if args.keep_trajectories > cfg.samples:
        raise _Refused(f"--keep-trajectories = {args.keep_trajectories}: must be ≤ samples = {cfg.samples}")
    out = _output_path(args, [("CONFIG", args.config)])
    processes = _processes(args)
    disk, memory = _study_needs(cfg, args.keep_trajectories, args.chunk)

    from .devices import initialize_distributed, is_writer
    from .paper import format_table
    from .results import atomic_h5

    initialize_distributed(processes)
    if is_writer():
        _make_folder(out.parent)  # removed again if the run fails
        _writable_folder(out.parent, "--out", out)
        _lock(out)
        _refuse_existing(out, args.force, cfg.to_json())
        _check_resources(out.parent, disk, memory, f"--out = {str(out)!r}")
        _kept(f"no results file was written; {str(out)!r} is unchanged" if out.exists()
              else f"nothing was written ({str(out)!r} was not created)")
    t0 = time.perf_counter()
    bar = _bar(cfg.samples, args.no_progress or not is_writer(), "study")
    if not is_writer():
        _run_study_into(None, cfg, bar, chunk=args.chunk)
        return 0
    with atomic_h5(out) as fh:
        summaries = _run_study_into(fh, cfg, bar, args.keep_trajectories, chunk=args.chunk)
    bar.close()
    print(format_table(summaries))
    print(f"wrote {out} ({cfg.samples} samples × {len(cfg.controllers)} controllers × "
          f"{cfg.n_steps} steps) in {time.perf_counter() - t0:.1f} s")
    return 0


# ---------------------------------------------------------------- sweep

def cmd_sweep(args) -> int:
    from .sweep import WorkDir, cell_configs, make_grid, share, sweep_identity

    base, file_grid = _load_config(args, allow_grid=True)
    grid = make_grid(file_grid, args.grid)
    configs = cell_configs(base, grid)
    n_cells = len(configs)
    job = args.cells  # (I, N) of `--cells I/N`, or None for a plain sweep
    out = _output_path(args, [("CONFIG", args.config)])
    work = WorkDir.for_output(out)
    if job and args.force:
        raise _Refused(f"--force: not with --cells (a job would discard the cells of the others); to start "
                       f"afresh, remove {str(work.path)!r} (and {str(out)!r}) before the jobs start")
    identity = sweep_identity(base, grid)
    processes = _processes(args)

    import h5py
    import numpy as np

    from .devices import from_writer, initialize_distributed, is_writer
    initialize_distributed(processes)
    # Process 0 alone looks at the files, locks and removes; the others follow its decisions.
    writer = is_writer()

    def other_sweep():
        how = "remove it, or run a plain sweep with --force" if job else "pass --force to discard it"
        return _Refused(f"--out = {str(out)!r}: unfinished work of a different sweep is in "
                        f"{str(work.path)!r}; {how}")
    complete = False
    if writer:
        if out.parent.exists():
            _lock(out, shared=job is not None)
        complete = _check_existing(out, identity, args.force) and not args.force
        old = work.identity()
        if not complete and old is not None and old != identity and not args.force:
            raise other_sweep()
        if args.force:
            work.remove()
    if from_writer(np.array(complete)):
        if writer:
            print(f"{out} is already complete for this sweep; nothing to do (--force recomputes it)")
        return 0

    from .provenance import describe_sweep
    from .results import WriteFailed, atomic_h5, remove_stale_partials, write_provenance
    from .study import nominal_plan, reference_steps
    from .sweep import read_cell_summaries, summary_table

    mine = share(n_cells, *job) if job else list(range(n_cells))
    who = f"job {job[0]}/{job[1]}" if job else "sweep"

    def cell_name(i):
        return f"cell {i + 1}/{n_cells} ({work.cell_path(i).name})"

    def verified(i, action):
        """Whether cell i is present and verified; a damaged one is removed, with one line."""
        if not work.cell_path(i).exists():
            return False
        reason = work.check(i)
        if reason is None:
            return True
        work.discard(i)
        print(f"dubins-jax: {cell_name(i)} {reason}; {action}", file=sys.stderr, flush=True)
        return False

    finished = np.zeros(n_cells, bool)
    if writer:
        _make_folder(out.parent)  # removed again if the run fails (and empty)
        _writable_folder(out.parent, "--out", out)
        _lock(out, shared=job is not None)
        if work.path.exists():
            remove_stale_partials(work.path / "x", any_name=True)
            for i in mine:  # each under its lock: another job may be writing it
                with work.cell_lock(i):
                    finished[i] = verified(i, "recomputing it")
        cell_disk = [_study_needs(c, chunk=args.chunk)[0] for c in configs]
        # The cells still to compute, then (a plain sweep) the assembled file while every
        # cell is on disk.
        disk = sum(cell_disk[i] for i in mine if not finished[i]) + (0 if job else sum(cell_disk))
        memory = max(_study_needs(configs[i], chunk=args.chunk)[1] for i in mine) if mine else 0
        _check_resources(out.parent, disk, memory, f"--out = {str(out)!r}")
        if not work.path.exists() and not job:
            # a run that fails before its first cell leaves no work folder (not a job's: the
            # folder is shared with the other jobs)
            _STACK.callback(_if_failed, lambda: work.remove() if not work.done(n_cells) else None)
        if work.start(identity) != identity:  # a job of another sweep started it just now
            raise other_sweep()
    done = set(np.nonzero(from_writer(finished))[0].tolist())
    todo = [i for i in mine if i not in done]

    def kept():
        n = len(work.done(n_cells)) if work.path.exists() else 0
        return (f"{n} of {n_cells} cells are finished and kept in {str(work.path)!r}; run the same "
                "command again to resume")
    _STATE["kept_fn"] = kept
    t0 = time.perf_counter()
    if job:
        print(f"{who}: its share is cells {', '.join(str(i + 1) for i in mine) or '(none)'} of {n_cells} "
              f"(cell k + 1 for every k with k mod {job[1]} = {job[0]}); {len(mine) - len(todo)} already done",
              flush=True)
    # The bar counts sample-steps: cells may differ in horizon, and the time left is the
    # sample-steps left over the rate of the cells so far (compilation left out).
    total = sum(configs[i].samples * configs[i].n_steps for i in mine)
    bar = _bar(total, args.no_progress or not writer, f"{who} ({len(mine) - len(todo)}/{len(mine)} cells done)",
               unit="sample-step", initial=sum(configs[i].samples * configs[i].n_steps for i in mine if i in done))
    # One reference length for the whole sweep, so that plans of equal cells are equal
    # whichever job computes them.
    max_k = max(c.tracker.lookahead for c in configs)
    plans, checks, keys = {}, {}, {}

    def plan_key(cfg):
        return json.dumps([cfg.to_dict()[k] for k in ("vehicle", "orbit", "start", "planner")]
                          + [cfg.dt, cfg.horizon, cfg.tracker.window])
    # Every plan first, each checked, so that a failed plan stops the sweep before any cell.
    for i in todo:
        cfg = configs[i]
        keys[i] = plan_key(cfg)
        if keys[i] not in plans:
            plans[keys[i]] = nominal_plan(cfg, n_steps=reference_steps(cfg, max_k))
            label = "plan" if n_cells == 1 else f"plan of cell {i + 1}/{n_cells}"
            checks[keys[i]] = _plan_checked(cfg, plans[keys[i]], label)
    computed = 0
    for i in todo:
        cfg = configs[i]
        bar.set_description(f"{who} cell {i + 1}/{n_cells}")
        steps = bar.per(cfg.n_steps)
        if not writer:
            _run_study_into(None, cfg, steps, plan=plans[keys[i]], chunk=args.chunk, check=checks[keys[i]])
            continue
        with work.cell_lock(i):
            if job and work.check(i) is None:  # another job (with an overlapping share) made it
                bar.skip(cfg.samples * cfg.n_steps)
                continue
            with work.write_cell(i) as fh:
                _run_study_into(fh, cfg, steps, plan=plans[keys[i]], chunk=args.chunk, check=checks[keys[i]])
            computed += 1
    bar.close()
    if not writer:
        return 0
    if job:
        n = len(work.done(n_cells))
        print(f"{who}: computed {computed} cells in {time.perf_counter() - t0:.1f} s; {n} of {n_cells} cells "
              f"are in {str(work.path)!r}"
              + ("; run the same sweep without --cells to assemble " + repr(str(out)) if n == n_cells
                 else "; the other jobs compute the rest, then a plain sweep assembles them"))
        return 0

    # Every cell checked again just before the assembly: an unverified cell is never assembled.
    for i in range(n_cells):
        reason = work.check(i)
        if reason is not None:
            work.discard(i)
            raise WriteFailed(f"{cell_name(i)} {reason} just before the assembly; it was removed and "
                              f"{str(out)!r} was not written; run the same command again to recompute it")
    cells = grid.cells()
    summaries = [read_cell_summaries(work.cell_path(i), configs[i].groups) for i in range(n_cells)]
    _STATE["kept_fn"] = lambda: (f"every cell is kept in {str(work.path)!r}; {str(out)!r} was not "
                                 "written; run the same command again to assemble it")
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
    from .paper import format_value
    keys = list(grid.keys)
    head = "".join(f"{k:>22}" for k in keys) + f"{'controller':>12}{'captured':>10}{'t_reach med':>13}" \
        f"{'cost med':>10}{'err med':>10}{'lag med':>10}"
    lines = [head, "-" * len(head)]
    for cell, summ in zip(cells, summaries):
        for c, s in summ.items():
            lines.append("".join(f"{str(cell[k]):>22}" for k in keys) + f"{c:>12}"
                         f"{s['captured_rate']:>10.1%}{format_value('{:.2f}', s['t_reach_median']):>13}"
                         f"{format_value('{:.3f}', s['control_cost_median']):>10}"
                         f"{format_value('{:.3f}', s['final_error_median']):>10}"
                         f"{format_value('{:.3f}', s['lag_median']):>10}")
    return "\n".join(lines)


# ---------------------------------------------------------------- plot

def _plottable(path: Path, text: str) -> None:
    """Refuse a file `plot` cannot draw: not HDF5, not ours, a `plan` file, or missing the
    groups its config names (a truncated or damaged file)."""
    import h5py
    try:
        with h5py.File(path, "r") as fh:
            if "config" not in fh.attrs:
                raise _Refused(f"FILE = {text!r}: not a dubins-jax results file (no config attribute)")
            try:
                cfg = json.loads(fh.attrs["config"])
            except (TypeError, ValueError):
                raise _Refused(f"FILE = {text!r}: its config attribute is not JSON; the file is damaged") from None
            if fh.attrs.get("kind") in ("falsify", "failure"):  # issue 14: its figures read these
                for g in ("falsify/states", "failure/g"):
                    if g.split("/")[0] in fh:
                        fh[g][()]
                return
            if fh.attrs.get("kind") == "tune":  # `dubins-jax tune`: its figure reads these
                for g in ("gradient/rollouts", "random_search/best_so_far", "validation/tuned/values"):
                    fh[g][()]
                return
            if "cells" in fh:
                groups = [f"cells/{i}" for i in range(len(fh["cells"]))]
                if not groups or "summary" not in fh:
                    raise _Refused(f"FILE = {text!r}: a sweep file without cells or summary; it is incomplete")
                names = [(g, c.rpartition(":")[2]) for g in groups
                         for c in json.loads(fh[g].attrs["config"])["controllers"]]
            elif isinstance(cfg, dict) and "controllers" in cfg:
                names = [("", c.rpartition(":")[2]) for c in cfg["controllers"]]
            elif "plan" in fh:
                raise _Refused(f"FILE = {text!r}: is a `dubins-jax plan` file; plot draws the files of "
                               "reproduce, study and sweep")
            else:
                raise _Refused(f"FILE = {text!r}: not a results file of reproduce, study or sweep")
            for g, c in names:
                grp = fh[g] if g else fh
                if c not in grp or "final_error" not in grp[c]:
                    raise _Refused(f"FILE = {text!r}: group {(g + '/' + c).lstrip('/')!r} is missing or "
                                   "incomplete; the file is damaged")
                grp[c]["final_error"][()]  # reads the data: a truncated file fails here
    except (OSError, KeyError, ValueError, TypeError) as err:
        raise _Refused(f"FILE = {text!r}: cannot be read as a results file ({_one_line(err)})") from None


def _one_line(err) -> str:
    text = str(err).strip().splitlines()
    return text[-1] if text else type(err).__name__


def _figures_into(out: Path, draw, inputs=()):
    """Draw figures into a hidden folder next to `out`, then move them into `out`: a failure
    leaves no half set of figures (and no folder this run created)."""
    import shutil

    from .results import WriteFailed, partial_path, replace_into
    tmp = partial_path(out)
    tmp.mkdir()
    try:
        try:
            written = draw(tmp)
        except OSError as err:
            raise WriteFailed(f"cannot write the figures into {str(out)!r}: {err.strerror or err}") from None
        _make_folder(out)
        names = [Path(w).name for w in written]
        replace_into({tmp / n: out / n for n in names}, forbidden=inputs)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return [out / n for n in names]


def cmd_plot(args) -> int:
    path = Path(args.file)
    _plottable(path, args.file)
    out = Path(args.out) if args.out else path.with_name(path.stem + "_figures")
    _folder_output(out, args.force)
    _make_folder(out.parent)
    _lock(out)
    _folder_output(out, args.force)
    _kept(f"no figures were written to {str(out)!r}")
    from .figures import plot_file

    def draw(tmp):
        try:
            return plot_file(path, tmp, args.format, args.dpi)
        except OSError as err:
            if str(getattr(err, "filename", "") or "").startswith(str(tmp)):
                raise  # writing a figure failed: reported as a write error
            raise _Refused(f"FILE = {args.file!r}: cannot be drawn ({_one_line(err)}); the file is "
                           "damaged or incomplete") from None
        except (KeyError, ValueError, TypeError, IndexError) as err:
            raise _Refused(f"FILE = {args.file!r}: cannot be drawn ({_one_line(err)}); the file is "
                           "damaged or incomplete") from None
    written = _figures_into(out, draw, (path,))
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
            values = []
            for n, r in enumerate(rows, start=2):
                row = [r.get(k) for k in ("x", "y", "theta")]
                if any(v is None or not v.strip() for v in row) or None in r:
                    raise _Refused(f"--starts = {text!r}: line {n} has {len(r) - (None in r)} of the 3 "
                                   "columns x, y, theta (or extra ones); every row needs all three")
                try:
                    values.append([float(v) for v in row])
                except ValueError:
                    raise _Refused(f"--starts = {text!r}: line {n} = {row}: expected three numbers") from None
            arr = np.array(values)
        else:
            raise _Refused(f"--starts = {text!r}: must be a .npy or .csv file")
    except (OSError, ValueError, EOFError) as err:
        raise _Refused(f"--starts = {text!r}: cannot be read ({_one_line(err)})") from None
    except UnicodeDecodeError:
        raise _Refused(f"--starts = {text!r}: a .csv must be UTF-8 text") from None
    if arr.dtype.kind not in "iuf":
        raise _Refused(f"--starts = {text!r}: holds {arr.dtype} values, expected numbers (B, 3)")
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise _Refused(f"--starts = {text!r}: shape {arr.shape}, expected (B, 3) with B ≥ 1")
    if not np.all(np.isfinite(arr)):
        raise _Refused(f"--starts = {text!r}: contains non-finite values")
    return arr.astype(np.float64)  # as read: centred on the orbit before any float32 (`plan_starts`)


def _positive(name, value):
    import math
    if not (value > 0 and math.isfinite(value)):
        raise _Refused(f"{name} = {value}: must be a finite number > 0")


#: the longest grid `plan` writes (2^20 steps: 52,429 s at --dt 0.05), where float32 time and
#: centred positions still resolve a step
PLAN_MAX_STEPS = 2**20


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
    _writable_folder(out.parent, "--out", args.out)
    if out.is_dir():
        raise _Refused(f"--out = {args.out!r}: is a folder, expected a .h5 file path")
    _not_an_input(out, [("--starts", args.starts)])
    starts = _read_starts(args.starts)
    _lock(out)
    _refuse_existing(out, args.force)

    import numpy as np

    from .dynamics import Vehicle
    from .frames import Orbit
    from .planning import WORDS, PlannerOptions, exact_join, plan_gap, plan_grid_steps, plan_starts
    from .results import atomic_h5, write_arrays, write_provenance

    vehicle = Vehicle(args.speed, args.turn_radius)
    orbit = Orbit(center, args.orbit_radius)
    t0 = time.perf_counter()
    # The ground truth, in float64 from the starts as read (not their float32 rounding), centred
    # on the orbit like the planner (`plan_starts`), so that a translated file gives the same times.
    offset = np.array([center[0], center[1], 0.0])
    exact_t = exact_join(starts - offset, vehicle, Orbit((0.0, 0.0), args.orbit_radius)).time
    n_grid = plan_grid_steps(float(np.max(exact_t)), args.dt)
    b = starts.shape[0]
    if n_grid > PLAN_MAX_STEPS:
        # Centring cannot help a start that is itself far from C: beyond this, float32 times and
        # positions no longer resolve a step (a start at (1e6, 1e6) stored jumps of 229,900 units
        # in 679 MB), so refuse rather than write a wrong trajectory.
        i = int(np.argmax(exact_t))
        raise _Refused(f"--starts = {args.starts!r}: start {i} ({', '.join(f'{v:.6g}' for v in starts[i])}) joins C "
                       f"after {exact_t[i]:.6g} s, a grid of {n_grid:,} steps of --dt {args.dt:g}; at most "
                       f"{PLAN_MAX_STEPS:,} steps are planned: use a larger --dt, or starts closer to the orbit")
    # the /plan datasets (float64 states, float32 controls) and the planner's arrays
    _check_resources(out.parent, b * (n_grid + 1) * 40 + 2**20, b * (n_grid + 1) * 96 + 2**26,
                     f"--out = {args.out!r}")
    p = plan_starts(starts, vehicle, orbit, args.dt, n_grid, PlannerOptions(method=args.method))
    seconds = time.perf_counter() - t0
    gap = plan_gap(np.asarray(p.time_to_orbit, np.float64), exact_t)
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

def _int_list(name, text):
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        values = ()
    if not values or min(values) < 1:
        raise _Refused(f"{name} = {text!r}: expected integers ≥ 1 separated by commas, or 'none'")
    return values


def cmd_bench(args) -> int:
    if args.what == "rare":
        from .bench.rare import bench_rare, format_rare
        say = None if args.json else (lambda msg: print(f"  {msg} ...", file=sys.stderr, flush=True))
        report = bench_rare(seed=args.seed, progress=say)
        print(json.dumps(report, indent=1, default=float) if args.json else format_rare(report))
        return 0
    if args.what == "tune":
        from .bench.tuning import bench_tuning, format_tuning
        say = None if args.json else (lambda msg: print(f"  {msg} ...", file=sys.stderr, flush=True))
        report = bench_tuning(args.seed, progress=say)
        print(json.dumps(report, indent=1) if args.json else format_tuning(report))
        return 0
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
    sizes = () if args.command_starts.strip().lower() == "none" else _int_list("--command-starts",
                                                                                 args.command_starts)
    report = bench_planner(args.starts, args.nlp_starts, args.turn_radius, args.orbit_radius, args.seed,
                           command_sizes=sizes)
    print(json.dumps(report, indent=1) if args.json else format_planner(report))
    return 0


def cmd_tune(args) -> int:
    from .tune.command import cmd_tune as run  # see dubins_jax/tune/command.py
    return run(args)


def cmd_falsify(args) -> int:
    from .rare_events.commands import cmd_falsify as run  # see dubins_jax/rare_events/commands.py
    return run(args)


def cmd_failure(args) -> int:
    from .rare_events.commands import cmd_failure as run
    return run(args)


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that every partial file is removed on the way out."""


def _on_sigterm(signum, frame):
    from .results import INTERRUPTED
    INTERRUPTED.set()
    raise _Terminated()


def _on_sigint(signum, frame):
    from .results import INTERRUPTED
    INTERRUPTED.set()  # kept even if the KeyboardInterrupt below lands where it is swallowed
    if frame is not None and frame.f_code.co_name == "_xla_gc_callback":
        # JAX's garbage-collection hook ignores exceptions (and prints a traceback for them):
        # deliver the interrupt again a moment later, once the hook has returned
        threading.Timer(0.05, os.kill, (os.getpid(), signal.SIGINT)).start()
        return
    raise KeyboardInterrupt


def _cache_args(p):
    p.add_argument("--cache-dir", metavar="DIR",
                   help="persistent compilation cache folder (default $DUBINS_JAX_CACHE_DIR, "
                        "else ~/.cache/dubins_jax)")
    p.add_argument("--no-cache", action="store_true",
                   help="do not use the persistent compilation cache (also DUBINS_JAX_CACHE=0)")


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    _use_all_cores()
    from .compile_cache import cache_dir, enable
    if enable(cache_dir(args.cache_dir, args.no_cache)) is None and args.cache_dir and not args.no_cache:
        # a speed-up only, so not an error; but say so when the user asked for this folder
        print(f"dubins-jax: --cache-dir = {args.cache_dir!r} cannot be created or written; "
              "running without the compilation cache", file=sys.stderr)
    from .provenance import record_command_line
    record_command_line(["dubins-jax", *(sys.argv[1:] if argv is None else argv)])
    from .results import WriteFailed
    _STATE.clear()
    _STATE.update(kept="nothing was written", failed=True)
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    from . import _interrupts_raise
    from .results import INTERRUPTED
    _interrupts_raise()  # from here on a Ctrl-C is handled below (before: dubins_jax/__init__)
    INTERRUPTED.clear()
    previous_int = None
    if threading.current_thread() is threading.main_thread() and \
            signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        previous_int = signal.signal(signal.SIGINT, _on_sigint)
    try:
        with _STACK:
            code = {"reproduce": cmd_reproduce, "study": cmd_study, "sweep": cmd_sweep, "plan": cmd_plan,
                    "bench": cmd_bench, "plot": cmd_plot, "tune": cmd_tune, "falsify": cmd_falsify,
                    "failure": cmd_failure}[args.command](args)
            if INTERRUPTED.is_set():  # the interrupt was swallowed on its way: report it as one
                raise KeyboardInterrupt
            _STATE["failed"] = False
            return code
    except (ConfigError, _Refused) as err:
        return _fail(str(err))
    except WriteFailed as err:
        return _fail(str(err), 1)
    except KeyboardInterrupt as err:
        kept = _STATE["kept_fn"]() if "kept_fn" in _STATE else _STATE["kept"]
        what = "terminated (SIGTERM)" if isinstance(err, _Terminated) else "interrupted"
        print(f"\ndubins-jax: {what}; {kept}", file=sys.stderr)
        code = 143 if isinstance(err, _Terminated) else 130
        if argv is None:
            # From the command line: leave now. Interpreter shutdown with XLA's threads cut off
            # mid-compile can crash (SIGSEGV) after the message; the clean-up is already done.
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
        return code
    except OSError as err:  # anything else the file system refused, as one line
        where = f" {err.filename!r}" if getattr(err, "filename", None) else ""
        return _fail(f"cannot access{where}: {err.strerror or _one_line(err)}", 1)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        if previous_int is not None:
            signal.signal(signal.SIGINT, previous_int)


if __name__ == "__main__":
    sys.exit(main())
