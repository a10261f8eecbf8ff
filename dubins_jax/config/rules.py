"""Validation: every key within its schema bounds, then the rules between keys.

`validate` runs once on the whole configuration, after every override, and raises
`ConfigError` naming the key, the value and what is allowed on the first bad value.  The
bounds of each key are the schema's (`schema.keys()`, checked by `schema.check`); the rules
written here are those between keys, each checked only where it applies:

- horizon: at least one and at most `MAX_STEPS` steps of dt;
- controllers: a non-empty list of built-ins and 'module:attribute' entries (imported here: a
  missing module or attribute is refused), each named once; `[gains.NAME]` for a controller
  of that list or a built-in, each value within the bounds of the key it stands for and a
  field of that controller's gains;
- vehicle.v_min ≤ speed ≤ vehicle.v_max, only with speed authority (their only use);
- disturbance.actuator_delay fewer than the horizon's steps;
- disturbance.speed_sigma and turn_radius_sigma (times disturbance.scale) at most a third of
  1 + their bias (gaussian: the true value is negative in at most 0.135% of samples), or
  below 1/√3 of it (uniform: never negative);
- samples at most the rows of start.file, when there is one;
- −u_max ≤ clf.a < min(u_max, v/R), only when the clf runs;
- pure_pursuit.distance ≤ 4 · tracker.window · speed · dt (its aim-point search), only when
  pure_pursuit runs.
"""

from __future__ import annotations

from ..controllers import CONTROLLERS
from ..errors import ConfigError
from ..starts import read_starts, resolve
from .controllers import builtin_gains, check_builtin_gains, user_controllers
from .schema import CLF_CONTROLLERS, MAX_STEPS, Config, check, group_name, keys, value


def _require(ok, name, v, allowed):
    if not ok:
        raise ConfigError(f"{name} = {v!r}: {allowed}")


def _sigma_keeps_sign(name, what, bias, sigma, scale, kind) -> None:
    """A vehicle σ that would make the true value, nominal × (1 + bias + scale·σ·ξ), negative
    for more than a few samples is refused (the bias alone is held above −1 by its bounds)."""
    mean, s = 1 + bias, scale * sigma
    scaled = f" (× disturbance.scale = {scale:g})" if scale != 1 else ""
    if kind == "uniform":
        _require(
            s * 3**0.5 < mean,
            name,
            sigma,
            f"must satisfy σ{scaled} < (1 + {what}_bias)/√3 = {mean / 3**0.5:.6g}: a uniform draw beyond "
            f"it makes the true {what.replace('_', ' ')} zero or negative",
        )
    else:
        _require(
            3 * s <= mean,
            name,
            sigma,
            f"must satisfy σ{scaled} ≤ (1 + {what}_bias)/3 = {mean / 3:.6g}: a larger σ makes the true "
            f"{what.replace('_', ' ')} negative in more than 0.135% of samples (16% at σ = 1)",
        )


def validate(cfg: Config) -> None:
    """Check every range; raise `ConfigError` on the first bad value.

    First each key against its schema bounds, in the schema's order; then the rules between
    keys, each only where it applies (see the module docstring).
    """
    for spec in keys().values():
        check(spec, value(cfg, spec.name))
    _require(cfg.n_steps >= 1, "horizon", cfg.horizon, f"must be at least one step of dt = {cfg.dt}")
    _require(
        cfg.n_steps <= MAX_STEPS,
        "horizon",
        cfg.horizon,
        f"must be at most {MAX_STEPS:,} steps of dt = {cfg.dt} (horizon ≤ {MAX_STEPS * cfg.dt:g} s)",
    )
    unknown = [c for c in cfg.controllers if c not in CONTROLLERS and ":" not in c]
    _require(
        not unknown and cfg.controllers,
        "controllers",
        list(cfg.controllers),
        f"must be a non-empty list from {sorted(CONTROLLERS)} or 'module:attribute' entries "
        f"naming a dubins_jax.Controller ({', '.join(map(repr, unknown))} is neither)",
    )
    names = [group_name(c) for c in cfg.controllers]
    repeated = sorted({c for c in names if names.count(c) > 1})
    _require(
        not repeated,
        "controllers",
        list(cfg.controllers),
        f"must name each controller once ({', '.join(repeated)} repeated)",
    )
    users = user_controllers(cfg)  # imports them: a missing module or attribute is refused here
    for name, table in cfg.gains.items():
        _require(
            name in users or name in CONTROLLERS,
            f"gains.{name}",
            table,
            f"no controller {name!r}: [gains.NAME] is for a built-in ({', '.join(sorted(CONTROLLERS))}) "
            f"or a 'module:attribute' controller of controllers ({', '.join(users) or 'none listed'})",
        )
        if name in CONTROLLERS:
            check_builtin_gains(name, table)
    effective = builtin_gains(cfg)  # unknown fields and wrong shapes are refused here
    v = cfg.vehicle
    if v.speed_authority:
        _require(
            v.v_min <= v.speed,
            "vehicle.v_min",
            v.v_min,
            f"must satisfy 0 < v_min <= speed = {v.speed:g} (speed authority is on)",
        )
        _require(
            v.v_max >= v.speed,
            "vehicle.v_max",
            v.v_max,
            f"must be finite and >= speed = {v.speed:g} (speed authority is on)",
        )
    d = cfg.disturbance
    _require(
        d.actuator_delay < max(cfg.n_steps, 1),
        "disturbance.actuator_delay",
        d.actuator_delay,
        f"must be fewer steps than the horizon ({cfg.n_steps} steps)",
    )
    for what, bias, sigma in (
        ("speed", d.speed_bias, d.speed_sigma),
        ("turn_radius", d.turn_radius_bias, d.turn_radius_sigma),
    ):
        _sigma_keeps_sign(f"disturbance.{what}_sigma", what, bias, sigma, d.scale, d.kind)
    if cfg.start.file:
        rows = read_starts(resolve(cfg.start.file, cfg.folder)).shape[0]
        _require(
            cfg.samples <= rows,
            "samples",
            cfg.samples,
            f"must be at most the {rows} rows of start.file {cfg.start.file!r} (leave samples out to run them all)",
        )
    if any(c in CLF_CONTROLLERS for c in cfg.controllers):
        u_max = v.speed / v.turn_radius
        u_top = min(u_max, v.speed / cfg.orbit.radius)
        a, where = effective["clf"].a, "gains.clf.a" if "a" in cfg.gains.get("clf", {}) else "clf.a"
        _require(
            -u_max <= a < u_top, where, a, f"must satisfy -u_max <= a < min(u_max, v/R), i.e. [{-u_max:g}, {u_top:g})"
        )
    if "pure_pursuit" in cfg.controllers:
        reach = 4 * cfg.tracker.window * v.speed * cfg.dt
        distance = effective["pure_pursuit"].distance
        where = (
            "gains.pure_pursuit.distance"
            if "distance" in cfg.gains.get("pure_pursuit", {})
            else "pure_pursuit.distance"
        )
        _require(
            distance <= reach,
            where,
            distance,
            f"must be > 0 and at most 4 * tracker.window * speed * dt = {reach:g} (the aim-point "
            "search; pure_pursuit runs)",
        )


def refuse_start_file(cfg: Config, why: str) -> None:
    """For a command that draws its own starts around start.nominal: a start.file is refused
    (`ConfigError`), `why` saying what the command draws."""
    if cfg.start.file:
        raise ConfigError(
            f"start.file = {cfg.start.file!r}: {why}, which a file's rows cannot give; leave start.file out"
        )
