"""Configuration: nested frozen dataclasses with defaults, validation and overrides.

This module is the edge where user input becomes parameters: every value is checked
here, before any work starts, and a bad one raises `ConfigError` naming the field,
the value and what is allowed (the command line turns that into one line and exit 2).

Sections and keys (every key has a default; see README "Configuration"):
    seed, samples, horizon, dt, delta, controllers
    vehicle.speed, vehicle.turn_radius, vehicle.speed_authority, vehicle.v_min, vehicle.v_max
    orbit.center, orbit.radius
    start.nominal
    disturbance.kind, .scale, .start_sigma, .control_sigma, .process_sigma, .drift
        (scale multiplies every σ, not the drift: a one-number disturbance magnitude)
    clf.a, clf.eps
    tracker.lookahead, .closeness, .k_y, .k_theta, .heading_sign, .window
    tvlqr.q, .r, .q_final;  vector_field.k_orbit, .k_chi;  pure_pursuit.distance;  kanayama.k_x
    planner.method, .n_intervals, .iterations, .learning_rate, .penalty_start,
            .penalty_end, .effort_weight, .gap_tolerance, .allow_unconverged

Validation runs once, on the whole configuration after every override (`from_dict` with
`overrides`), so the order of `--set` flags never decides whether a config is accepted, and
a cross-field rule is checked only where it applies (pure_pursuit.distance only when
pure_pursuit runs, v_min/v_max against the speed only with speed authority, clf.a only when
the clf runs).  Integer fields take integers (an integral float such as 64.0 too), and
every field has a documented upper bound (`LIMITS`) so that a typo such as 1e9 is refused
rather than run for hours.
"""
from __future__ import annotations

import dataclasses
import json
import os
import math
import tomllib
from dataclasses import dataclass, field

from .controllers import (CONTROLLERS, CORRECTED, PAPER, ClfGains, KanayamaGains, PurePursuitGains, TrackerGains,
                          TvlqrGains, VectorFieldGains, import_controller)
from .errors import ConfigError
from .starts import read_starts, resolve


@dataclass(frozen=True)
class VehicleConfig:
    speed: float = 1.0
    turn_radius: float = 2.0
    speed_authority: bool = False  # only kanayama_v commands a speed, in [v_min, v_max]
    v_min: float = 0.5
    v_max: float = 1.5


@dataclass(frozen=True)
class OrbitConfig:
    center: tuple = (0.0, 0.0)
    radius: float = 2.0


@dataclass(frozen=True)
class StartConfig:
    nominal: tuple = (10.0, 1.0, math.pi - 0.2)
    file: str = ""  # .npy (S, 3) or .csv with columns x, y, theta; relative to the config's folder


@dataclass(frozen=True)
class WindConfig:
    mean: tuple = (0.0, 0.0)
    sigma: tuple = (0.0, 0.0)
    gust_sigma: tuple = (0.0, 0.0)
    gust_tau: float = 1.0


@dataclass(frozen=True)
class DisturbanceConfig:
    kind: str = "gaussian"
    scale: float = 1.0
    start_sigma: tuple = (1.0, 1.0, 0.2)
    control_sigma: float = 0.0
    process_sigma: tuple = (0.0, 0.0, 0.0)
    drift: tuple = (0.0, 0.0)
    measurement_sigma: tuple = (0.0, 0.0, 0.0)
    speed_bias: float = 0.0
    speed_sigma: float = 0.0
    turn_radius_bias: float = 0.0
    turn_radius_sigma: float = 0.0
    actuator_delay: int = 0
    actuator_tau: float = 0.0
    wind: WindConfig = field(default_factory=WindConfig)


@dataclass(frozen=True)
class ClfConfig:
    a: float = 0.0
    eps: float = 1.0


@dataclass(frozen=True)
class TrackerConfig:
    lookahead: int = 5
    closeness: float = 0.25
    k_y: float = 2.0
    k_theta: float = 1.0
    heading_sign: str = "corrected"
    window: int = 20


@dataclass(frozen=True)
class TvlqrConfig:
    q: tuple = (1.0, 1.0, 1.0)
    r: float = 1.0
    q_final: tuple = (10.0, 10.0, 10.0)


@dataclass(frozen=True)
class VectorFieldConfig:
    k_orbit: float = 2.0
    k_chi: float = 1.0


@dataclass(frozen=True)
class PurePursuitConfig:
    distance: float = 1.5


@dataclass(frozen=True)
class KanayamaConfig:
    k_x: float = 1.0


@dataclass(frozen=True)
class PlannerConfig:
    method: str = "shooting"
    n_intervals: int = 100
    iterations: int = 0  # 0: the method's default (shooting 200, dense 4000)
    learning_rate: float = 0.0  # 0: the method's default (shooting 0.07, dense 0.1)
    penalty_start: float = 10.0
    penalty_end: float = 1.0e4
    effort_weight: float = 1.0e-3
    # A plan that did not converge, or whose time is more than gap_tolerance (relative) off the
    # exact minimum time, stops a study unless allow_unconverged (see README "Reliability").
    gap_tolerance: float = 0.02
    allow_unconverged: bool = False


# Upper bounds of the integer fields (and of the step count), documented in the README's
# configuration table: beyond them a run would take hours or overflow int32 indices.
SEED_MAX = 2**32 - 1  # jax.random.PRNGKey keeps 32 bits of the seed: larger seeds alias
LIMITS = {"samples": 2**31 - 1, "tracker.lookahead": 1000, "tracker.window": 1000,
          "disturbance.actuator_delay": 10_000,
          "planner.n_intervals": 10_000, "planner.iterations": 100_000}
MAX_STEPS = 10**6  # horizon / dt
CLF_CONTROLLERS = ("clf",)  # the controllers that read clf.a and clf.eps


@dataclass(frozen=True)
class Config:
    seed: int = 0
    samples: int = 4096
    horizon: float = 60.0
    dt: float = 0.05
    delta: float = 0.5
    controllers: tuple = ("clf", "open_loop", "mclf", "mclf_paper")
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
    # A user controller's gains: name → {field: value} (see `user_controllers`), on top of
    # the defaults of its `Controller.gains`.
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


# ---------------------------------------------------------------- type coercion

def _fail(name, value, allowed):
    raise ConfigError(f"{name} = {value!r}: {allowed}")


def _as_float(name, v):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        _fail(name, v, "must be a number")
    try:
        v = float(v)
    except OverflowError:
        _fail(name, v, "must be a finite number")
    if math.isnan(v):
        _fail(name, v, "must not be NaN")
    return v


def _as_int(name, v):
    if isinstance(v, bool) or not isinstance(v, int):
        if isinstance(v, float) and v.is_integer():
            return int(v)
        _fail(name, v, "must be an integer (a float is accepted only when it is integral)")
    return int(v)


def _as_vector(n):
    def conv(name, v):
        if not isinstance(v, (list, tuple)) or len(v) != n:
            _fail(name, v, f"must be a list of {n} numbers")
        return tuple(_as_float(name, x) for x in v)
    return conv


def _as_bool(name, v):
    if not isinstance(v, bool):
        _fail(name, v, "must be true or false")
    return v


def _as_str(name, v):
    if not isinstance(v, str):
        _fail(name, v, "must be a string")
    return v


def _as_str_list(name, v):
    if not isinstance(v, (list, tuple)) or not all(isinstance(x, str) for x in v):
        _fail(name, v, "must be a list of strings")
    return tuple(v)


_TYPES = {float: _as_float, int: _as_int, str: _as_str, bool: _as_bool}


def _converter(section_cls, key):
    default = getattr(section_cls(), key)
    if key == "controllers":
        return _as_str_list
    if isinstance(default, tuple):
        return _as_vector(len(default))
    return _TYPES[type(default)]


_SECTIONS = {f.name: f.default_factory for f in dataclasses.fields(Config)
             if f.default_factory is not dataclasses.MISSING and f.name != "gains"}


def _section(name: str, cls, value: dict, base):
    """A section's dataclass from a table: unknown keys and wrong types are errors; a
    nested section (disturbance.wind) is a table or dotted keys ("wind.mean")."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    nested = {f.name: f.default_factory for f in fields.values() if f.default_factory is not dataclasses.MISSING}
    out, subs = {}, {}
    for sub, v in value.items():
        head, _, rest = sub.partition(".")
        if rest and head in nested:
            subs.setdefault(head, {})[rest] = v
            continue
        if sub not in fields:
            _fail(f"{name}.{sub}", v, f"unknown key; {name} has {', '.join(sorted(fields))}")
        if sub in nested:
            if not isinstance(v, dict):
                _fail(f"{name}.{sub}", v, "must be a table of keys")
            subs.setdefault(sub, {}).update(v)
            continue
        out[sub] = _converter(cls, sub)(f"{name}.{sub}", v)
    for sub, table in subs.items():
        out[sub] = _section(f"{name}.{sub}", nested[sub], table, getattr(base, sub))
    return dataclasses.replace(base, **out)


def _gains_table(value, base: dict) -> dict:
    """`[gains.NAME]` tables: name → {field: number or list of numbers} (checked against
    the controller's gains in `validate`)."""
    if not isinstance(value, dict):
        _fail("gains", value, "must be a table of [gains.NAME] tables")
    out = {k: dict(v) for k, v in base.items()}
    for name, table in value.items():
        head, _, rest = name.partition(".")
        if rest:  # a dotted key gains.NAME.field from --set or --grid
            table, name = {rest: table}, head
        if not isinstance(table, dict):
            _fail(f"gains.{name}", table, "must be a table of gain = value")
        for k, v in table.items():
            if isinstance(v, (list, tuple)):
                v = tuple(_as_float(f"gains.{name}.{k}", x) for x in v)
            else:
                v = _as_float(f"gains.{name}.{k}", v)
            out.setdefault(name, {})[k] = v
    return out


def merge(data: dict, more: dict) -> dict:
    """`data` with the keys of `more` on top (sections merged key by key); neither is changed."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    for k, v in more.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


def from_dict(data: dict, base: Config | None = None, check: bool = True) -> Config:
    """Build a `Config` from a nested dict (unknown keys and wrong types are errors) and,
    unless `check` is false, validate the whole of it (`validate`)."""
    base = base or Config()
    top = {}
    sections = {name: {} for name in _SECTIONS}
    gains = base.gains
    for key, value in data.items():
        if key in _SECTIONS:
            if not isinstance(value, dict):
                _fail(key, value, "must be a table of keys")
            sections[key] = value
        elif key == "gains":
            gains = _gains_table(value, gains)
        elif key in {f.name for f in dataclasses.fields(Config)} and key != "folder":
            top[key] = _converter(Config, key)(key, value)
        else:
            _fail(key, value, "unknown key; see README 'Configuration' for the keys")
    replaced = {name: _section(name, _SECTIONS[name], sections[name], getattr(base, name))
                for name in _SECTIONS}
    cfg = dataclasses.replace(base, **top, **replaced, gains=gains)
    if check:
        validate(cfg)
    return cfg


def known_keys() -> set:
    """Every configuration key, dotted: "samples", "vehicle.turn_radius",
    "disturbance.wind.gust_sigma", ... (a user controller's `gains.NAME.field` keys are
    known only once its module is imported: see `validate`)."""
    def walk(prefix, cls):
        out = set()
        for g in dataclasses.fields(cls):
            if g.default_factory is not dataclasses.MISSING and dataclasses.is_dataclass(g.default_factory):
                out |= walk(f"{prefix}{g.name}.", g.default_factory)
            else:
                out.add(prefix + g.name)
        return out
    keys = set()
    for f in dataclasses.fields(Config):
        if f.name in _SECTIONS:
            keys |= walk(f"{f.name}.", _SECTIONS[f.name])
        elif f.name != "gains":
            keys.add(f.name)
    return keys


def parse_override(text: str) -> dict:
    """`section.key=value` (value read as a TOML value) → nested dict."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected KEY=VALUE, e.g. vehicle.turn_radius=1.5")
    key, raw = text.split("=", 1)
    key = key.strip()
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()  # a bare word such as paper is read as a string
    parts = key.split(".")
    if len(parts) > 3 or not all(parts):
        raise ConfigError(f"--set {key} = {raw!r}: KEY must be 'key', 'section.key' or "
                          "'section.table.key' (disturbance.wind.mean, gains.NAME.k)")
    if len(parts) == 3:
        return {parts[0]: {parts[1]: {parts[2]: value}}}
    return {parts[0]: {parts[1]: value}} if len(parts) == 2 else {parts[0]: value}


def overrides_dict(overrides: list[str]) -> dict:
    """`--set` overrides merged in order (a later flag wins) into one nested dict."""
    data = {}
    for text in overrides:
        data = merge(data, parse_override(text))
    return data


def with_overrides(cfg: Config, overrides: list[str], check: bool = True) -> Config:
    """Apply every `--set` override first, then validate the result once."""
    return from_dict(overrides_dict(overrides), base=cfg, check=check)


# ---------------------------------------------------------------- validation

def _require(ok, name, value, allowed):
    if not ok:
        _fail(name, value, allowed)


def _finite_positive(name, v, zero_ok=False):
    ok = (v >= 0 if zero_ok else v > 0) and math.isfinite(v)
    _require(ok, name, v, f"must be a finite number {'≥' if zero_ok else '>'} 0")


def _int_range(name, v, lo):
    hi = LIMITS[name]
    _require(lo <= v <= hi, name, v, f"must be an integer in [{lo}, {hi:,}]")


def validate(cfg: Config) -> None:
    """Check every range; raise `ConfigError` on the first bad value.

    Cross-field rules are checked only where they apply (see the module docstring).
    """
    for name in ("horizon", "dt", "delta"):
        _finite_positive(name, getattr(cfg, name))
    _int_range("samples", cfg.samples, 1)
    _require(0 <= cfg.seed <= SEED_MAX, "seed", cfg.seed,
             f"must be an integer in [0, 2^32 − 1 = {SEED_MAX}] (the PRNG key keeps 32 bits of the seed)")
    _require(cfg.n_steps >= 1, "horizon", cfg.horizon, f"must be at least one step of dt = {cfg.dt}")
    _require(cfg.n_steps <= MAX_STEPS, "horizon", cfg.horizon,
             f"must be at most {MAX_STEPS:,} steps of dt = {cfg.dt} (horizon ≤ {MAX_STEPS * cfg.dt:g} s)")
    unknown = [c for c in cfg.controllers if c not in CONTROLLERS and ":" not in c]
    _require(not unknown and cfg.controllers, "controllers", list(cfg.controllers),
             f"must be a non-empty list from {sorted(CONTROLLERS)} or 'module:attribute' entries "
             f"naming a dubins_jax.Controller ({', '.join(map(repr, unknown))} is neither)")
    names = [group_name(c) for c in cfg.controllers]
    repeated = sorted({c for c in names if names.count(c) > 1})
    _require(not repeated, "controllers", list(cfg.controllers),
             f"must name each controller once ({', '.join(repeated)} repeated)")
    users = user_controllers(cfg)  # imports them: a missing module or attribute is refused here
    for name, table in cfg.gains.items():
        _require(name in users or name in CONTROLLERS, f"gains.{name}", table,
                 f"no controller {name!r}: [gains.NAME] is for a built-in ({', '.join(sorted(CONTROLLERS))}) "
                 f"or a 'module:attribute' controller of controllers ({', '.join(users) or 'none listed'})")
        if name in CONTROLLERS:
            _check_builtin_gains(name, table)
    effective = builtin_gains(cfg)  # unknown fields and wrong shapes are refused here
    v = cfg.vehicle
    _finite_positive("vehicle.speed", v.speed)
    _finite_positive("vehicle.turn_radius", v.turn_radius)
    _finite_positive("vehicle.v_min", v.v_min)
    _finite_positive("vehicle.v_max", v.v_max)
    if v.speed_authority:
        _require(v.v_min <= v.speed, "vehicle.v_min", v.v_min,
                 f"must satisfy 0 < v_min <= speed = {v.speed:g} (speed authority is on)")
        _require(v.v_max >= v.speed, "vehicle.v_max", v.v_max,
                 f"must be finite and >= speed = {v.speed:g} (speed authority is on)")
    o = cfg.orbit
    _finite_positive("orbit.radius", o.radius)
    _require(all(math.isfinite(c) for c in o.center), "orbit.center", list(o.center), "must be finite")
    _require(all(math.isfinite(c) for c in cfg.start.nominal), "start.nominal", list(cfg.start.nominal),
             "must be 3 finite numbers (x, y, theta)")
    d = cfg.disturbance
    _require(d.kind in ("gaussian", "uniform"), "disturbance.kind", d.kind,
             "must be 'gaussian' or 'uniform'")
    _finite_positive("disturbance.scale", d.scale, zero_ok=True)
    for name in ("start_sigma", "process_sigma"):
        vals = getattr(d, name)
        _require(all(s >= 0 and math.isfinite(s) for s in vals), f"disturbance.{name}", list(vals),
                 "must be 3 finite numbers ≥ 0")
    _finite_positive("disturbance.control_sigma", d.control_sigma, zero_ok=True)
    _require(all(math.isfinite(s) for s in d.drift), "disturbance.drift", list(d.drift), "must be finite")
    _require(all(s >= 0 and math.isfinite(s) for s in d.measurement_sigma), "disturbance.measurement_sigma",
             list(d.measurement_sigma), "must be 3 finite numbers ≥ 0 (σx, σy, σθ)")
    for name in ("speed", "turn_radius"):
        bias, sigma = getattr(d, f"{name}_bias"), getattr(d, f"{name}_sigma")
        _require(math.isfinite(bias) and bias > -1, f"disturbance.{name}_bias", bias,
                 "must be a finite number > −1 (the true value is nominal × (1 + bias + σ·ξ))")
        _finite_positive(f"disturbance.{name}_sigma", sigma, zero_ok=True)
    _int_range("disturbance.actuator_delay", d.actuator_delay, 0)
    _require(d.actuator_delay < max(cfg.n_steps, 1), "disturbance.actuator_delay", d.actuator_delay,
             f"must be fewer steps than the horizon ({cfg.n_steps} steps)")
    _finite_positive("disturbance.actuator_tau", d.actuator_tau, zero_ok=True)
    w = d.wind
    _require(all(math.isfinite(s) for s in w.mean), "disturbance.wind.mean", list(w.mean), "must be 2 finite numbers")
    for name in ("sigma", "gust_sigma"):
        vals = getattr(w, name)
        _require(all(s >= 0 and math.isfinite(s) for s in vals), f"disturbance.wind.{name}", list(vals),
                 "must be 2 finite numbers ≥ 0")
    _finite_positive("disturbance.wind.gust_tau", w.gust_tau)
    if cfg.start.file:
        rows = read_starts(resolve(cfg.start.file, cfg.folder)).shape[0]
        _require(cfg.samples <= rows, "samples", cfg.samples,
                 f"must be at most the {rows} rows of start.file {cfg.start.file!r} (leave samples out to run them all)")
    _require(math.isfinite(cfg.clf.a), "clf.a", cfg.clf.a, "must be a finite number")
    if any(c in CLF_CONTROLLERS for c in cfg.controllers):
        u_max = v.speed / v.turn_radius
        u_top = min(u_max, v.speed / o.radius)
        a, where = effective["clf"].a, "gains.clf.a" if "a" in cfg.gains.get("clf", {}) else "clf.a"
        _require(-u_max <= a < u_top, where, a,
                 f"must satisfy -u_max <= a < min(u_max, v/R), i.e. [{-u_max:g}, {u_top:g})")
    _finite_positive("clf.eps", cfg.clf.eps)
    t = cfg.tracker
    _int_range("tracker.lookahead", t.lookahead, 0)
    for name in ("closeness", "k_y", "k_theta"):
        _finite_positive(f"tracker.{name}", getattr(t, name))
    _require(t.heading_sign in ("corrected", "paper"), "tracker.heading_sign", t.heading_sign,
             "must be 'corrected' or 'paper'")
    _int_range("tracker.window", t.window, 1)
    q = cfg.tvlqr
    for name in ("q", "q_final"):
        vals = getattr(q, name)
        _require(all(x >= 0 and math.isfinite(x) for x in vals), f"tvlqr.{name}", list(vals),
                 "must be 3 finite numbers >= 0")
    _finite_positive("tvlqr.r", q.r)
    for name in ("k_orbit", "k_chi"):
        _finite_positive(f"vector_field.{name}", getattr(cfg.vector_field, name))
    _finite_positive("pure_pursuit.distance", cfg.pure_pursuit.distance)
    if "pure_pursuit" in cfg.controllers:
        reach = 4 * t.window * v.speed * cfg.dt
        distance = effective["pure_pursuit"].distance
        where = "gains.pure_pursuit.distance" if "distance" in cfg.gains.get("pure_pursuit", {}) else "pure_pursuit.distance"
        _require(distance <= reach, where, distance,
                 f"must be > 0 and at most 4 * tracker.window * speed * dt = {reach:g} (the aim-point "
                 "search; pure_pursuit runs)")
    _finite_positive("kanayama.k_x", cfg.kanayama.k_x)
    p = cfg.planner
    _require(p.method in ("shooting", "dense", "exact"), "planner.method", p.method,
             "must be 'shooting', 'dense' or 'exact'")
    _int_range("planner.n_intervals", p.n_intervals, 1)
    _require(0 <= p.iterations <= LIMITS["planner.iterations"], "planner.iterations", p.iterations,
             f"must be an integer in [1, {LIMITS['planner.iterations']:,}], or 0 for the method's default")
    _require(p.learning_rate >= 0 and math.isfinite(p.learning_rate), "planner.learning_rate",
             p.learning_rate, "must be a finite number > 0, or 0 for the method's default")
    for name in ("penalty_start", "penalty_end"):
        _finite_positive(f"planner.{name}", getattr(p, name))
    _finite_positive("planner.effort_weight", p.effort_weight, zero_ok=True)
    _finite_positive("planner.gap_tolerance", p.gap_tolerance)


# ---------------------------------------------------------------- user controllers

def refuse_start_file(cfg: Config, why: str) -> None:
    """For a command that draws its own starts around start.nominal: a start.file is refused
    (`ConfigError`), `why` saying what the command draws."""
    if cfg.start.file:
        raise ConfigError(f"start.file = {cfg.start.file!r}: {why}, which a file's rows cannot give; "
                          "leave start.file out")


def group_name(spec: str) -> str:
    """The results group of a controller entry: the name, or the attribute of 'module:attr'."""
    return spec.rpartition(":")[2] if ":" in spec else spec


def _check_builtin_gains(name: str, table: dict) -> None:
    """The ranges of a built-in's `[gains.NAME]` values (those of the section keys they stand for)."""
    for field_name, value in table.items():
        key = f"gains.{name}.{field_name}"
        if field_name == "a":
            _require(not isinstance(value, tuple) and math.isfinite(value), key, value, "must be a finite number")
        elif field_name == "lookahead":
            _require(not isinstance(value, tuple) and float(value).is_integer(), key, value,
                     "must be an integer (reference steps)")
            _require(0 <= value <= LIMITS["tracker.lookahead"], key, value,
                     f"must be an integer in [0, {LIMITS['tracker.lookahead']:,}]")
        elif field_name == "heading_sign":
            _require(name == "mclf", key, value, "only mclf has a heading sign to set (mclf_paper's is the "
                     "paper's, -1, by definition; kanayama_v's is +1)")
            _require(value in (CORRECTED, PAPER), key, value, "must be 1 (corrected) or -1 (the paper's sign)")
        elif field_name in ("q", "q_final"):
            _require(isinstance(value, tuple) and all(x >= 0 and math.isfinite(x) for x in value), key,
                     list(value) if isinstance(value, tuple) else value, "must be 3 finite numbers >= 0")
        elif not isinstance(value, tuple):
            _finite_positive(key, value)


def _section_gains(cfg: Config) -> dict:
    """Name → gains of every built-in from the sections `[clf]`, `[tracker]` (all three
    trackers' k_y and k_theta, mclf's and mclf_paper's lookahead and closeness), `[tvlqr]`,
    `[vector_field]`, `[pure_pursuit]` and `[kanayama]`."""
    t = cfg.tracker
    sign = CORRECTED if t.heading_sign == "corrected" else PAPER
    return {
        "clf": ClfGains(cfg.clf.a, cfg.clf.eps),
        "open_loop": (),
        "mclf": TrackerGains(t.k_y, t.k_theta, sign, t.lookahead, t.closeness),
        "mclf_paper": TrackerGains(t.k_y, t.k_theta, PAPER, t.lookahead, t.closeness),
        "tvlqr": TvlqrGains(tuple(cfg.tvlqr.q), cfg.tvlqr.r, tuple(cfg.tvlqr.q_final)),
        "vector_field": VectorFieldGains(cfg.vector_field.k_orbit, cfg.vector_field.k_chi),
        "pure_pursuit": PurePursuitGains(cfg.pure_pursuit.distance),
        "kanayama_v": KanayamaGains(cfg.kanayama.k_x, t.k_y, t.k_theta),
    }


def builtin_gains(cfg: Config) -> dict:
    """Name → gains (a NamedTuple of Python numbers) of every built-in controller: the
    sections' values (see `_section_gains`), with each controller's own `[gains.NAME]` table
    on top.  `ConfigError` on a field the controller does not have."""
    out = {}
    for name, gains in _section_gains(cfg).items():
        table = cfg.gains.get(name)
        out[name] = _with_gain_values(CONTROLLERS[name]._replace(gains=gains), table).gains if table else gains
    return out


def _with_gain_values(ctrl, values: dict):
    """`ctrl` with the gains of `values` (field → number or tuple) set; ConfigError on an
    unknown field or a wrong shape."""
    g = ctrl.gains
    fields = list(g._fields) if hasattr(g, "_fields") else (list(g) if isinstance(g, dict) else [])
    new = {}
    for k, v in values.items():
        if k not in fields:
            _fail(f"gains.{ctrl.name}.{k}", v, f"unknown gain; {ctrl.name} has "
                  f"{', '.join(fields) if fields else 'no named gains (its gains are not a NamedTuple or dict)'}")
        old = g[k] if isinstance(g, dict) else getattr(g, k)
        n_old = len(old) if isinstance(old, (tuple, list)) else None
        n_new = len(v) if isinstance(v, tuple) else None
        if n_old != n_new:
            _fail(f"gains.{ctrl.name}.{k}", list(v) if n_new else v,
                  f"must be {'a list of %d numbers' % n_old if n_old else 'a number'} (as its default {old!r})")
        if not all(math.isfinite(x) for x in (v if n_new else (v,))):
            _fail(f"gains.{ctrl.name}.{k}", v, "must be finite")
        new[k] = v
    gains = {**g, **new} if isinstance(g, dict) else g._replace(**new) if new else g
    return ctrl._replace(gains=gains)


def user_controllers(cfg: Config) -> dict:
    """Attribute name → `Controller` (with the config's `[gains.NAME]` applied) of every
    'module:attribute' entry of `cfg.controllers`, in order."""
    out = {}
    for spec in cfg.controllers:
        if ":" in spec:
            ctrl = import_controller(spec, cfg.folder)
            out[ctrl.name] = _with_gain_values(ctrl, cfg.gains.get(ctrl.name, {}))
    return out


def read_toml(path) -> dict:
    """The raw table of a TOML file; a missing or malformed file is a `ConfigError`."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except OSError as err:
        raise ConfigError(f"config file {str(path)!r}: cannot be read ({err.strerror})") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"config file {str(path)!r}: malformed TOML ({err})") from None
    except UnicodeDecodeError as err:
        raise ConfigError(f"config file {str(path)!r}: is not UTF-8 text (byte 0x{err.object[err.start]:02x} "
                          f"at offset {err.start}); TOML files must be UTF-8") from None


def load_toml(path, allow_grid: bool = False, overrides=(), check: bool = True):
    """Read a TOML config file (every key optional) into a validated `Config`.

    `overrides` (`--set` texts) are applied on top of the file before the one validation;
    `check=False` skips it (a sweep validates each cell instead of its base).
    With `allow_grid`, an optional `[grid]` table (dotted config keys → lists of values,
    used by `dubins-jax sweep`) is split off and returned too: (Config, grid dict).
    """
    data = read_toml(path)
    grid = data.pop("grid", None)
    if grid is not None and not allow_grid:
        raise ConfigError(f"grid = {grid!r}: this file defines a sweep; run it with `dubins-jax sweep`")
    if grid is not None and not isinstance(grid, dict):
        _fail("grid", grid, "must be a table of KEY = [values]")
    folder = os.path.dirname(os.path.abspath(str(path)))
    merged = merge(data, overrides_dict(list(overrides)))
    cfg = from_dict(merged, base=Config(folder=folder), check=False)
    if cfg.start.file and "samples" not in merged:  # the file's rows, all of them
        cfg = dataclasses.replace(cfg, samples=read_starts(resolve(cfg.start.file, folder)).shape[0])
    if check:
        validate(cfg)
    return (cfg, grid or {}) if allow_grid else cfg
