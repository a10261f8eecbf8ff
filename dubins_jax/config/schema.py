"""The configuration schema: every key's type, default, bounds and meaning, declared once.

Each section is a frozen dataclass; each of its fields is declared with `key(default, doc,
...)`, which keeps the field's description (a `Key`) in the dataclass field's metadata, next to
its default.  `keys()` reads them back as a table keyed by dotted name ("vehicle.turn_radius",
"disturbance.wind.gust_sigma"); `rules.validate` checks every value against its `Key`'s
bounds (`check`) and `reference.reference_markdown` writes the configuration reference from
the same table, so the bounds documented are the bounds enforced.

Bounds are per field: a number is always finite, an integer lies in [lo, hi], a string is one
of its `choices`, each number of a list lies within the bounds.  A rule between fields (clf.a
against u_max and v/R, pure_pursuit.distance against the aim-point search, ...) is written
in `rules.py` and only described here (`Key.rule`), for the reference.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from dataclasses import dataclass, field
from typing import NamedTuple

from ..errors import ConfigError


class Key(NamedTuple):
    """One configuration key, as documented and as checked.

    Attributes:
        name: the dotted key, e.g. "vehicle.turn_radius" (set by `keys()`).
        type: "number", "integer", "boolean", "string", "list of N numbers" or "list of strings".
        default: the dataclass default.
        doc: one line on what it means.
        lo, hi: the bounds (None: none); a number is always finite, an integer lies in [lo, hi].
        lo_open: the value must exceed `lo` (> lo rather than >= lo).
        choices: the allowed values of a string key.
        allowed: the refusal's words ("must be ..."), where they are not the bounds' own.
        rule: a rule between keys that `rules.validate` checks too (for the reference).
    """

    name: str
    type: str
    default: object
    doc: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple = ()
    allowed: str = ""
    rule: str = ""

    @property
    def numeric(self) -> bool:
        return self.type in ("number", "integer") or self.type.endswith(" numbers")

    def refusal(self) -> str:
        """What a refused value is told: "must be ..." (the bounds in words)."""
        if self.allowed:
            return self.allowed
        if self.choices:
            names = [repr(c) for c in self.choices]
            return f"must be {', '.join(names[:-1])} or {names[-1]}" if len(names) > 1 else f"must be {names[0]}"
        if self.type == "integer":
            return f"must be an integer in [{self.lo}, {self.hi:,}]"
        bound = f" {'>' if self.lo_open else '≥'} {self.lo:g}" if self.lo is not None else ""
        if self.type == "number":
            return f"must be a finite number{bound}"
        return f"must be {self.type.removeprefix('list of ')[: -len(' numbers')]} finite numbers{bound}"

    def bounds(self) -> str:
        """The bounds in a few symbols, for the reference: "> 0", "[1, 1,000]", "finite"."""
        if self.choices:
            names = [f'"{c}"' for c in self.choices]
            return f"{', '.join(names[:-1])} or {names[-1]}" if len(names) > 1 else names[0]
        if self.type == "integer":
            return f"[{self.lo:,}, {self.hi:,}]"
        if not self.numeric:
            return ""
        low = f"{'>' if self.lo_open else '≥'} {self.lo:g}" if self.lo is not None else "finite"
        high = f", ≤ {self.hi:g}" if self.hi is not None else ""
        return ("each " if self.type != "number" else "") + low + high


def key(default, doc: str, **bounds):
    """A dataclass field with this default, described by `doc` and `bounds` (see `Key`)."""
    return field(default=default, metadata={"key": bounds | {"doc": doc}})


def type_name(default, name: str = "") -> str:
    """The `Key.type` of a key with this default (also what `parse` converts a value to)."""
    if name == "controllers":
        return "list of strings"
    if isinstance(default, tuple):
        return f"list of {len(default)} numbers"
    return {bool: "boolean", int: "integer", float: "number", str: "string"}[type(default)]


# Upper bounds of the integer fields (and of the step count): beyond them a run would take
# hours or overflow int32 indices.
SEED_MAX = 2**32 - 1  # jax.random.PRNGKey keeps 32 bits of the seed: larger seeds alias
LIMITS = {
    "samples": 2**31 - 1,
    "tracker.lookahead": 1000,
    "tracker.window": 1000,
    "disturbance.actuator_delay": 10_000,
    "planner.n_intervals": 10_000,
    "planner.iterations": 100_000,
}
MAX_STEPS = 10**6  # horizon / dt
CLF_CONTROLLERS = ("clf",)  # the controllers that read clf.a and clf.eps

_POSITIVE = {"lo": 0.0, "lo_open": True}
_NONNEGATIVE = {"lo": 0.0}
_VEHICLE = "the true value per sample is nominal × (1 + bias + σ·ξ), ξ ~ N(0, 1)"
_SIGN_RULE = (
    "scale · σ ≤ (1 + {bias})/3, so that the true {what} is negative in at most 0.135% of samples "
    "(refused beyond, not truncated); with kind = uniform, scale · σ < (1 + {bias})/√3 (never negative)"
)
_BIAS = {
    "lo": -1.0,
    "lo_open": True,
    "allowed": "must be a finite number > −1 (the true value is nominal × (1 + bias + σ·ξ))",
}


@dataclass(frozen=True)
class VehicleConfig:
    """The vehicle: its nominal speed and minimum turn radius, and the speeds `kanayama_v` may command."""

    speed: float = key(1.0, "constant forward speed v (m/s)", **_POSITIVE)
    turn_radius: float = key(2.0, "minimum turn radius r (m); the yaw rate is clipped to ±u_max = v/r", **_POSITIVE)
    speed_authority: bool = key(
        False, "whether `kanayama_v` may command a speed, in [v_min, v_max] (no other controller does)"
    )
    v_min: float = key(
        0.5,
        "the lowest speed kanayama_v may command",
        **_POSITIVE,
        rule="v_min ≤ speed, checked only with speed authority (the only use)",
    )
    v_max: float = key(
        1.5,
        "the highest speed kanayama_v may command",
        **_POSITIVE,
        rule="v_max ≥ speed, checked only with speed authority (the only use)",
    )


@dataclass(frozen=True)
class OrbitConfig:
    """The loiter circle C the vehicle is to join."""

    center: tuple = key((0.0, 0.0), "centre of the loiter circle C (m)", allowed="must be finite")
    radius: float = key(2.0, "radius R of the loiter circle C (m)", **_POSITIVE)


@dataclass(frozen=True)
class StartConfig:
    """Where the rollouts start: draws around a nominal start, or the rows of a file."""

    nominal: tuple = key(
        (10.0, 1.0, math.pi - 0.2),
        "the nominal start x, y, θ (m, m, rad; θ = π − 0.2), around which starts are drawn; also the start of the plan",
        allowed="must be 3 finite numbers (x, y, theta)",
    )
    file: str = key(
        "",
        "a `.npy` (S, 3) or `.csv` (header x, y, theta) file of starts, relative to the config "
        "file's folder: the study flies exactly these, in order (`start_sigma` offsets on top); "
        "`samples` defaults to its rows. `tune`, `falsify` and `failure` refuse it: they draw "
        'starts around `start.nominal`. "": none',
        rule="samples ≤ the file's rows",
    )


@dataclass(frozen=True)
class WindConfig:
    """Wind: a constant wind per sample and Ornstein–Uhlenbeck gusts, on top of `disturbance.drift`."""

    mean: tuple = key((0.0, 0.0), "mean of the constant wind of each sample (m/s), on top of `disturbance.drift`")
    sigma: tuple = key(
        (0.0, 0.0), "σ per axis of the constant wind of each sample, ~ N(mean, diag σ²) (m/s)", **_NONNEGATIVE
    )
    gust_sigma: tuple = key((0.0, 0.0), "stationary σ per axis of the Ornstein–Uhlenbeck gusts (m/s)", **_NONNEGATIVE)
    gust_tau: float = key(1.0, "correlation time τ of the gusts (s)", **_POSITIVE)


@dataclass(frozen=True)
class DisturbanceConfig:
    """What perturbs a rollout: start offsets, noises, model mismatch, actuator delay and lag, wind."""

    kind: str = key(
        "gaussian",
        "distribution of every noise: gaussian, or uniform with the same standard deviation, U(−√3σ, √3σ)",
        choices=("gaussian", "uniform"),
    )
    scale: float = key(
        1.0, "multiplies every σ of this section (not the drift): a one-number disturbance magnitude", **_NONNEGATIVE
    )
    start_sigma: tuple = key((1.0, 1.0, 0.2), "σ of the start offsets in x, y, θ (m, m, rad)", **_NONNEGATIVE)
    control_sigma: float = key(0.0, "σ of the noise added to the commanded yaw rate, per step (rad/s)", **_NONNEGATIVE)
    process_sigma: tuple = key((0.0, 0.0, 0.0), "σ of the process noise on x, y, θ, per √s", **_NONNEGATIVE)
    drift: tuple = key((0.0, 0.0), "velocity of the medium, added to the vehicle's (m/s)", allowed="must be finite")
    measurement_sigma: tuple = key(
        (0.0, 0.0, 0.0),
        "σ of the noise on the state the controllers see (x, y, θ)",
        **_NONNEGATIVE,
        allowed="must be 3 finite numbers ≥ 0 (σx, σy, σθ)",
    )
    speed_bias: float = key(0.0, f"relative error of the true speed: {_VEHICLE}", **_BIAS)
    speed_sigma: float = key(
        0.0,
        "σ of the true speed's relative error per sample (see speed_bias)",
        **_NONNEGATIVE,
        rule=_SIGN_RULE.format(bias="speed_bias", what="speed"),
    )
    turn_radius_bias: float = key(0.0, f"relative error of the true minimum turn radius: {_VEHICLE}", **_BIAS)
    turn_radius_sigma: float = key(
        0.0,
        "σ of the true turn radius's relative error per sample",
        **_NONNEGATIVE,
        rule=_SIGN_RULE.format(bias="turn_radius_bias", what="turn radius"),
    )
    actuator_delay: int = key(
        0,
        "steps between a command and its effect",
        lo=0,
        hi=LIMITS["disturbance.actuator_delay"],
        rule="fewer than the horizon's steps",
    )
    actuator_tau: float = key(0.0, "time constant of a first-order actuator lag (s); 0: no lag", **_NONNEGATIVE)
    wind: WindConfig = field(default_factory=WindConfig)


@dataclass(frozen=True)
class ClfConfig:
    """The loiter CLF's gains (`clf`).  `[gains.clf]` is the preferred way to set them: its values
    go on top of these."""

    a: float = key(
        0.0,
        "the loiter CLF's a, the yaw rate far outside C (rad/s)",
        rule="−u_max ≤ a < min(u_max, v/R), checked only when `clf` runs",
    )
    eps: float = key(1.0, "the loiter CLF's ε, the width of its blend (m)", **_POSITIVE)


@dataclass(frozen=True)
class TrackerConfig:
    """The trackers' gains (`mclf`, `mclf_paper`; k_y and k_theta also `kanayama_v`'s) and the
    nearest-point search along the plan.  `[gains.NAME]` is the preferred way to set one
    controller's gain: its values go on top of these."""

    lookahead: int = key(
        5,
        "reference steps the tracker (mclf, mclf_paper) aims ahead of the nearest point",
        lo=0,
        hi=LIMITS["tracker.lookahead"],
    )
    closeness: float = key(
        0.25, "distance to the reference under which the tracker stops looking ahead (m)", **_POSITIVE
    )
    k_y: float = key(2.0, "cross-track gain K_y of mclf, mclf_paper and kanayama_v", **_POSITIVE)
    k_theta: float = key(1.0, "heading gain K_θ of mclf, mclf_paper and kanayama_v", **_POSITIVE)
    heading_sign: str = key(
        "corrected",
        "mclf's sign of the heading term (mclf_paper always uses the paper's)",
        choices=("corrected", "paper"),
    )
    window: int = key(
        20, "half-width of the nearest-point search along the reference (steps)", lo=1, hi=LIMITS["tracker.window"]
    )


@dataclass(frozen=True)
class TvlqrConfig:
    """The weights of `tvlqr`.  `[gains.tvlqr]` is the preferred way to set them: its values go
    on top of these."""

    q: tuple = key(
        (1.0, 1.0, 1.0),
        "diagonal state weights of tvlqr on x, y, θ",
        **_NONNEGATIVE,
        allowed="must be 3 finite numbers >= 0",
    )
    r: float = key(1.0, "control weight of tvlqr", **_POSITIVE)
    q_final: tuple = key(
        (10.0, 10.0, 10.0),
        "diagonal final-state weights of tvlqr on x, y, θ",
        **_NONNEGATIVE,
        allowed="must be 3 finite numbers >= 0",
    )


@dataclass(frozen=True)
class VectorFieldConfig:
    """The gains of `vector_field`.  `[gains.vector_field]` is the preferred way to set them: its
    values go on top of these."""

    k_orbit: float = key(2.0, "vector_field's gain on the distance to C", **_POSITIVE)
    k_chi: float = key(1.0, "vector_field's gain on the course error", **_POSITIVE)


@dataclass(frozen=True)
class PurePursuitConfig:
    """The look-ahead of `pure_pursuit`.  `[gains.pure_pursuit]` is the preferred way to set it:
    its value goes on top of this."""

    distance: float = key(
        1.5,
        "pure_pursuit's look-ahead distance L along the plan (m)",
        **_POSITIVE,
        rule="≤ 4 · tracker.window · speed · dt (the aim-point search), checked only when `pure_pursuit` runs",
    )


@dataclass(frozen=True)
class KanayamaConfig:
    """`kanayama_v`'s own gain (its k_y, k_theta are `[tracker]`'s).  `[gains.kanayama_v]` is the
    preferred way to set its gains: its values go on top of these."""

    k_x: float = key(
        1.0, "kanayama_v's along-track gain K_x (its K_y, K_θ are tracker.k_y, tracker.k_theta)", **_POSITIVE
    )


@dataclass(frozen=True)
class PlannerConfig:
    """The plan the tracking controllers follow: the method and its optimiser's settings."""

    method: str = key(
        "shooting",
        "the planner: shooting (switching times), dense (one control per interval) or exact (the Dubins solution)",
        choices=("shooting", "dense", "exact"),
    )
    n_intervals: int = key(100, "control intervals of the dense planner", lo=1, hi=LIMITS["planner.n_intervals"])
    iterations: int = key(
        0,
        "optimiser iterations; 0: the method's default (shooting 200, dense 4000)",
        lo=0,
        hi=LIMITS["planner.iterations"],
        allowed=f"must be an integer in [1, {LIMITS['planner.iterations']:,}], or 0 for the method's default",
    )
    learning_rate: float = key(
        0.0,
        "optimiser step size; 0: the method's default (shooting 0.07, dense 0.1)",
        **_NONNEGATIVE,
        allowed="must be a finite number > 0, or 0 for the method's default",
    )
    penalty_start: float = key(10.0, "weight of the terminal-constraint penalty at the first iteration", **_POSITIVE)
    penalty_end: float = key(1.0e4, "weight of the terminal-constraint penalty at the last iteration", **_POSITIVE)
    effort_weight: float = key(1.0e-3, "weight of the control effort in the planner's cost", **_NONNEGATIVE)
    # A plan that did not converge, or whose time is more than gap_tolerance (relative) off the
    # exact minimum time, stops a study unless allow_unconverged (see the docs' Reliability page).
    gap_tolerance: float = key(
        0.02, "the largest |T − T*| / max(T*, 1 s) of a usable plan (T* the exact minimum time)", **_POSITIVE
    )
    allow_unconverged: bool = key(
        False, "use a plan that did not converge or is off by more than gap_tolerance (with a warning) rather than stop"
    )


@dataclass(frozen=True)
class Config:
    """The whole configuration. Its top-level keys are the seed, the number of samples, the time
    grid and the controllers to run; each section is a frozen dataclass of its own."""

    seed: int = key(
        0,
        "root seed of every random draw (the PRNG key keeps 32 bits: larger seeds would alias)",
        lo=0,
        hi=SEED_MAX,
        allowed=f"must be an integer in [0, 2^32 − 1 = {SEED_MAX}] (the PRNG key keeps 32 bits of the seed)",
    )
    samples: int = key(4096, "Monte-Carlo samples (rollouts) per controller", lo=1, hi=LIMITS["samples"])
    horizon: float = key(
        60.0,
        "simulated time (s), H = round(horizon / dt) steps",
        **_POSITIVE,
        rule=f"at least 1 and at most {MAX_STEPS:,} steps of dt",
    )
    dt: float = key(0.05, "time step (s)", **_POSITIVE)
    delta: float = key(0.5, "half-width δ of the band around C that counts as reached (m)", **_POSITIVE)
    controllers: tuple = key(
        ("clf", "open_loop", "mclf", "mclf_paper"),
        'the controllers to run: built-in names and "module:attribute" entries naming a '
        "`dubins_jax.Controller` (see [Your own controller](../guides/own-controller.md))",
        rule="non-empty, each known and named once",
    )
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    orbit: OrbitConfig = field(default_factory=OrbitConfig)
    start: StartConfig = field(default_factory=StartConfig)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    clf: ClfConfig = field(default_factory=ClfConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    tvlqr: TvlqrConfig = field(default_factory=TvlqrConfig)
    vector_field: VectorFieldConfig = field(default_factory=VectorFieldConfig)
    pure_pursuit: PurePursuitConfig = field(default_factory=PurePursuitConfig)
    kanayama: KanayamaConfig = field(default_factory=KanayamaConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    # A controller's gains: name → {field: value} (see `GAINS`), on top of the defaults of its
    # `Controller.gains` (a user's) or of the sections above (a built-in's).
    gains: dict = field(default_factory=dict)
    # The config file's folder, where `start.file` and a user controller's module are looked
    # for ("" for the working directory); not part of the study's parameters.
    folder: str = field(default="", compare=False)

    @property
    def groups(self) -> tuple:
        """The results group of each controller: its name, or the attribute of 'module:attr'."""
        return tuple(group_name(c) for c in self.controllers)

    @property
    def n_steps(self) -> int:
        """Number of rollout steps, round(horizon / dt) (huge when that overflows, so that
        `validate` refuses it against MAX_STEPS rather than raising OverflowError)."""
        ratio = self.horizon / self.dt
        return int(round(ratio)) if math.isfinite(ratio) and ratio < 2**62 else 2**62

    def to_dict(self) -> dict:
        """Nested plain-Python dict (tuples as lists), as stored in results files."""
        out = _plain(dataclasses.asdict(self))
        out.pop("folder", None)
        return out

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)


def _plain(x):
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def group_name(spec: str) -> str:
    """The results group of a controller entry: the name, or the attribute of 'module:attr'."""
    return spec.rpartition(":")[2] if ":" in spec else spec


# The sections of `Config` (name → dataclass); `gains` is a table of tables of its own.
SECTIONS = {
    f.name: f.default_factory
    for f in dataclasses.fields(Config)
    if f.default_factory is not dataclasses.MISSING and f.name != "gains"
}


def keys() -> dict:
    """Dotted name → `Key` of every configuration key that has a description, in the order of
    the dataclasses (a field without one is left out: `tests/test_config.py` refuses that)."""
    return dict(_keys())


@functools.cache
def _keys() -> tuple:
    def walk(prefix, cls):
        out = {}
        for f in dataclasses.fields(cls):
            if f.default_factory is not dataclasses.MISSING and dataclasses.is_dataclass(f.default_factory):
                out |= walk(f"{prefix}{f.name}.", f.default_factory)
            elif "key" in f.metadata:
                name = prefix + f.name
                out[name] = Key(name, type_name(f.default, f.name), f.default, **f.metadata["key"])
        return out

    return tuple(walk("", Config).items())


def value(cfg: Config, name: str):
    """The value of dotted key `name` in `cfg`."""
    for part in name.split("."):
        cfg = getattr(cfg, part)
    return cfg


def within(spec: Key, v) -> bool:
    """Whether the number `v` lies within `spec`'s bounds (a number is also finite)."""
    if spec.type != "integer" and not math.isfinite(v):
        return False
    if spec.lo is not None and not (v > spec.lo if spec.lo_open else v >= spec.lo):
        return False
    return spec.hi is None or v <= spec.hi


def check(spec: Key, v, name: str | None = None) -> None:
    """`ConfigError` ("NAME = VALUE: must be ...") unless `v` is within `spec`'s bounds or choices;
    `name` is the key named in the message (`spec.name` unless given)."""
    if spec.choices:
        ok = v in spec.choices
    elif spec.numeric:
        ok = all(within(spec, x) for x in v) if isinstance(v, tuple) else within(spec, v)
    else:
        return
    if not ok:
        raise ConfigError(f"{name or spec.name} = {list(v) if isinstance(v, tuple) else v!r}: {spec.refusal()}")


# `[gains.NAME]`: a controller's gains set by name, the fields of its `gains` NamedTuple.
GAINS = Key(
    "gains.NAME.FIELD",
    "number or list of numbers",
    None,
    "a gain of controller NAME (a built-in's name, or a \"module:attribute\" controller's attribute): "
    "each field of its `gains` NamedTuple, a number or a list as long as its default; a built-in's "
    "value goes on top of the section key it stands for (below)",
    rule="a known controller and field; a built-in's within the bounds of its section key",
)

# The fields of each built-in's gains and the section key each stands for (its default and its
# bounds); a `[gains.NAME]` value goes on top of the section's.  mclf_paper's heading sign is
# the paper's by definition: no key sets it.
BUILTIN_GAIN_KEYS = {
    "clf": {"a": "clf.a", "eps": "clf.eps"},
    "open_loop": {},
    "mclf": {
        "k_y": "tracker.k_y",
        "k_theta": "tracker.k_theta",
        "heading_sign": "tracker.heading_sign",
        "lookahead": "tracker.lookahead",
        "closeness": "tracker.closeness",
    },
    "mclf_paper": {
        "k_y": "tracker.k_y",
        "k_theta": "tracker.k_theta",
        "lookahead": "tracker.lookahead",
        "closeness": "tracker.closeness",
    },
    "tvlqr": {"q": "tvlqr.q", "r": "tvlqr.r", "q_final": "tvlqr.q_final"},
    "vector_field": {"k_orbit": "vector_field.k_orbit", "k_chi": "vector_field.k_chi"},
    "pure_pursuit": {"distance": "pure_pursuit.distance"},
    "kanayama_v": {"k_x": "kanayama.k_x", "k_y": "tracker.k_y", "k_theta": "tracker.k_theta"},
}
