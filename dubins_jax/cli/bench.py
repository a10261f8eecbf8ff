"""`dubins-jax bench [rollouts | planner | tune | rare]`: benchmarks, ratios measured side by side."""

from __future__ import annotations

import json
import sys

from ..bench import bench_planner, bench_rollouts, format_planner, format_rollouts
from ..bench.peers import openturns_missing
from ..bench.rare import bench_rare, compare_peers, format_peers, format_rare
from ..bench.tuning import bench_tuning, format_tuning
from .context import RunContext
from .errors import Refused
from .flags import int_arg, int_list, positive


def add_parser(sub, common) -> None:
    p = sub.add_parser("bench", help="benchmarks, ratios measured side by side")
    p.add_argument(
        "what",
        nargs="?",
        default="rollouts",
        choices=("rollouts", "planner", "tune", "rare"),
        help="rollouts (default): closed-loop steps/s against NumPy, Numba and fused XLA; "
        "planner: plans/s and optimality gap against IPOPT; tune: tuned gains against "
        "the defaults, random search and a grid (--seed; fixed sizes); rare: failure "
        "probabilities near 1e-6 by is, ce, subset against plain Monte Carlo (--seed)",
    )
    p.add_argument(
        "--samples", type=int_arg("--samples", 1), default=65536, help="rollouts: starts per batch (default 65536)"
    )
    p.add_argument(
        "--steps", type=int_arg("--steps", 1), default=1000, help="rollouts: steps per rollout (default 1000)"
    )
    p.add_argument(
        "--repeats",
        type=int_arg("--repeats", 1),
        default=3,
        help="rollouts: timed runs per measurement, the median is reported (default 3)",
    )
    p.add_argument(
        "--no-fused",
        action="store_true",
        help="rollouts: skip xla_fused_clf (it holds all samples x steps elements at once)",
    )
    p.add_argument("--starts", type=int_arg("--starts", 1), default=1024, help="planner: random starts (default 1024)")
    p.add_argument(
        "--nlp-starts", type=int_arg("--nlp-starts", 1), help="how many of them the NLP solves (default: all)"
    )
    p.add_argument("--turn-radius", type=float, default=2.0)
    p.add_argument("--orbit-radius", type=float, default=2.0)
    p.add_argument("--seed", type=int_arg("--seed", 0, 2**32 - 1), default=0)
    p.add_argument(
        "--command-starts",
        default="1,1024",
        metavar="N,N,...",
        help="planner: also time the whole plan command, cold and warm cache, on these "
        "numbers of starts (default 1,1024; 'none' skips it)",
    )
    p.add_argument(
        "--peers",
        action="store_true",
        help="rare: instead, ours (mc, is, ce, subset, ...) against OpenTURNS's subset sampling, FORM, SORM "
        "and FORM-centred importance sampling on cases of known p, each on the same rollout budget "
        "(needs the peers extra: pip install 'dubins_jax[peers]')",
    )
    p.add_argument(
        "--seeds",
        type=int_arg("--seeds", 1, 1000),
        default=5,
        help="rare --peers: runs per case and method, seeds --seed, --seed + 1, ... (default 5)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=run)


def _run_peers(args) -> int:
    say = None if args.json else (lambda msg: print(f"  {msg} ...", file=sys.stderr, flush=True))
    report = compare_peers(seeds=args.seeds, first_seed=args.seed, progress=say)
    print(json.dumps(report, indent=1, default=float) if args.json else format_peers(report))
    return 0


def run(args, ctx: RunContext) -> int:
    if args.peers:
        if args.what != "rare":
            raise Refused(f"--peers: only with bench rare, not bench {args.what}")
        missing = openturns_missing()
        if missing:
            raise Refused(missing)
        return _run_peers(args)
    if args.what == "rare":
        say = None if args.json else (lambda msg: print(f"  {msg} ...", file=sys.stderr, flush=True))
        report = bench_rare(seed=args.seed, progress=say)
        print(json.dumps(report, indent=1, default=float) if args.json else format_rare(report))
        return 0
    if args.what == "tune":
        say = None if args.json else (lambda msg: print(f"  {msg} ...", file=sys.stderr, flush=True))
        report = bench_tuning(args.seed, progress=say)
        print(json.dumps(report, indent=1) if args.json else format_tuning(report))
        return 0
    if args.what == "rollouts":
        say = None if args.json else (lambda msg: print(f"  measuring {msg} ...", file=sys.stderr, flush=True))
        report = bench_rollouts(args.samples, args.steps, args.repeats, fused=not args.no_fused, progress=say)
        print(json.dumps(report, indent=1) if args.json else format_rollouts(report))
        return 0
    positive("--turn-radius", args.turn_radius)
    positive("--orbit-radius", args.orbit_radius)
    sizes = () if args.command_starts.strip().lower() == "none" else int_list("--command-starts", args.command_starts)
    report = bench_planner(
        args.starts, args.nlp_starts, args.turn_radius, args.orbit_radius, args.seed, command_sizes=sizes
    )
    print(json.dumps(report, indent=1) if args.json else format_planner(report))
    return 0
