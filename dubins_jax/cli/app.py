"""Command line: `dubins-jax COMMAND`, one of the commands `build_parser` registers (also `python -m dubins_jax`).

Bad input (a flag, a config file or value, a grid, an output path) is reported as one
line naming the field, the value and what is allowed, with exit status 2, before any
work starts and before any file is written.  No command writes over a file it did not
create unless --force, nor over one of its inputs; a run holds its output's lock, so a
second run on the same output refuses at once (exit 2; `sweep --cells` jobs share the
lock, see `sweep`); a write error is one line (exit
1) with the partial file removed; Ctrl-C or SIGTERM says what was kept (exit 130 / 143).
See the docs' Reliability page.

On a CPU the commands use every core: unless XLA_FLAGS already sets it, they ask XLA
for one host device per core, and the sample axis is sharded over them.

Each command is a module of this package with its flags (`add_parser`) and its `run(args,
ctx)`; the machinery they share is in `errors`, `context`, `signals`, `outputs`, `locks`,
`resources`, `plans`, `flags` and `bars`.  This module imports only the standard library
and the stdlib-only modules of the package at its top: the commands, and with them the
library and JAX, are imported by `build_parser`, after `main` has made a Ctrl-C during those
seconds of imports one line (see `signals`).
"""

from __future__ import annotations

import argparse
import os
import sys

import dubins_jax

from ..compile_cache import cache_dir, enable
from ..errors import ConfigError
from . import signals
from .context import RunContext
from .errors import Abandoned, Refused, fail, one_line


class Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line and exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


class TopParser(Parser):
    """The top-level parser: a bare `dubins-jax` prints the version and the commands (exit 0)."""

    def parse_args(self, args=None, namespace=None):
        args = sys.argv[1:] if args is None else list(args)
        if not args:
            self._print_message(f"{self.prog} {dubins_jax.__version__}\n\n{self.format_help()}", sys.stdout)
            self.exit(0)
        parsed = super().parse_args(_joined_values(args), namespace)
        out = getattr(parsed, "out", None)
        if out is not None and not out.strip():
            # not the default path: an empty value is more likely a shell variable left unset
            self.error(f"--out = {out!r}: is empty; expected a path (leave --out out for the command's default)")
        return parsed


#: flags whose value may start with '-' (`--cells -1/2`), which argparse would take for a flag
#: ("expected one argument"): given as `--cells=-1/2`, the value reaches the flag's own check
DASHED_VALUES = ("--cells",)


def _joined_values(args: list) -> list:
    out: list = []
    for a in args:
        if out and out[-1] in DASHED_VALUES and a.startswith("-") and a != "--" and a[1:2].isdigit():
            out[-1] = f"{out[-1]}={a}"
        else:
            out.append(a)
    return out


def common(p):
    """--set and --no-progress, for the commands that run a study's config."""
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config key with a TOML value; repeat it for several keys, "
        "e.g. --set vehicle.turn_radius=1.5 --set samples=1000",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def cache_args(p):
    p.add_argument(
        "--cache-dir",
        metavar="DIR",
        help="persistent compilation cache folder (default $DUBINS_JAX_CACHE_DIR, else ~/.cache/dubins_jax)",
    )
    p.add_argument(
        "--no-cache", action="store_true", help="do not use the persistent compilation cache (also DUBINS_JAX_CACHE=0)"
    )


def build_parser() -> argparse.ArgumentParser:
    # Deliberately lazy: the commands import the library and JAX (seconds), which `main` lets
    # happen only once a Ctrl-C is handled (`signals.quiet_while_importing`).
    from . import basin, bench, failure, falsify, plan, plot, reproduce, study, sweep, tune

    parser = TopParser(prog="dubins-jax")
    parser.add_argument("--version", action="version", version=f"%(prog)s {dubins_jax.__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser, title="commands", metavar="COMMAND")
    for command in (reproduce, study, sweep, basin, plan, bench, plot, tune, falsify, failure):
        command.add_parser(sub, common)  # each sets its `run` as the default of `args.run`
    # from the commands just registered, so that the description cannot leave one out
    parser.description = f"Command line: `dubins-jax {' | '.join(sub.choices)}` (also `python -m dubins_jax`)."
    for p in sub.choices.values():
        cache_args(p)
    return parser


def use_all_cores():
    """One XLA host device per core, unless XLA_FLAGS already sets the count (before JAX
    starts its backend, which reads the flags then)."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        n = os.cpu_count() or 1
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()


def _cache_not_written(err: OSError) -> None:
    """One line for the first compilation-cache entry that cannot be written (a speed-up only)."""
    print(
        f"dubins-jax: warning: the compilation cache cannot be written ({err.strerror or one_line(err)}); "
        "running on without saving what is compiled",
        file=sys.stderr,
    )


def main(argv=None) -> int:
    """Run one command; returns its exit status.  `argv=None` is the command line itself
    (`dubins-jax`, `python -m dubins_jax`: sys.argv, Ctrl-C handled from the first import,
    and an interrupt leaves the process at once)."""
    if argv is None:
        signals.quiet_while_importing()
    args = build_parser().parse_args(argv)
    use_all_cores()
    if (
        enable(cache_dir(args.cache_dir, args.no_cache), _cache_not_written) is None
        and args.cache_dir
        and not args.no_cache
    ):
        # a speed-up only, so not an error; but say so when the user asked for this folder
        print(
            f"dubins-jax: --cache-dir = {args.cache_dir!r} cannot be created or written; "
            "running without the compilation cache",
            file=sys.stderr,
        )
    # Deliberately lazy, as in `build_parser` (which has imported them already: look-ups only).
    from ..controllers import ControllerError
    from ..provenance import record_command_line
    from ..results import INTERRUPTED, WriteFailed

    record_command_line(["dubins-jax", *(sys.argv[1:] if argv is None else argv)])
    ctx = RunContext()
    restore = signals.raise_interrupts(INTERRUPTED)  # from here on a Ctrl-C is handled below
    try:
        with ctx:
            code = args.run(args, ctx)
            if INTERRUPTED.is_set():  # the interrupt was swallowed on its way: report it as one
                raise signals.pending()
            ctx.succeeded()
            return code
    except (ConfigError, Refused, ControllerError) as err:  # ControllerError: a user's act, first traced
        return fail(str(err))
    except WriteFailed as err:
        return fail(str(err), 1)
    except Abandoned as err:
        code = fail(str(err), 1)
        if argv is None:  # a thread still blocks in the library: leave without waiting for it
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
        return code
    except KeyboardInterrupt as err:
        # a writer that saw the flag raises a plain KeyboardInterrupt (`results.INTERRUPTED`)
        terminated = isinstance(err, signals.Terminated) or isinstance(signals.pending(), signals.Terminated)
        what = "terminated (SIGTERM)" if terminated else "interrupted"
        print(f"\ndubins-jax: {what}; {ctx.kept}", file=sys.stderr)
        code = 143 if terminated else 130
        if argv is None:
            # From the command line: leave now. Interpreter shutdown with XLA's threads cut off
            # mid-compile can crash (SIGSEGV) after the message; the clean-up is already done.
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
        return code
    except OSError as err:  # anything else the file system refused, as one line
        where = f" {err.filename!r}" if getattr(err, "filename", None) else ""
        return fail(f"cannot access{where}: {err.strerror or one_line(err)}", 1)
    finally:
        restore()


if __name__ == "__main__":
    sys.exit(main())
