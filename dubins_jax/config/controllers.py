"""A configuration's controllers and their gains: the built-ins' from the sections, a user's
from its `Controller.gains`, each with its `[gains.NAME]` table on top.

The importing of a 'module:attribute' controller is `controllers.registry.import_controller`'s;
this module applies the config's values to what it returns.
"""

from __future__ import annotations

import math

from ..controllers import CONTROLLERS, CORRECTED, PAPER, import_controller
from ..errors import ConfigError
from .schema import BUILTIN_GAIN_KEYS, Config, Key, check, keys, value

_POSITIVE = Key("", "number", None, "", lo=0.0, lo_open=True)  # a field the built-in lacks


def _fail(name, v, allowed):
    raise ConfigError(f"{name} = {v!r}: {allowed}")


def _require(ok, name, v, allowed):
    if not ok:
        _fail(name, v, allowed)


def check_builtin_gains(name: str, table: dict) -> None:
    """The ranges of a built-in's `[gains.NAME]` values: those of the section keys they stand
    for (a field the controller lacks is refused later, by `builtin_gains`)."""
    schema = keys()
    for field_name, v in table.items():
        key = f"gains.{name}.{field_name}"
        if field_name == "a":
            _require(not isinstance(v, tuple), key, v, schema["clf.a"].refusal())
            check(schema["clf.a"], v, key)
        elif field_name == "lookahead":
            _require(not isinstance(v, tuple) and float(v).is_integer(), key, v, "must be an integer (reference steps)")
            check(schema["tracker.lookahead"], v, key)
        elif field_name == "heading_sign":
            _require(
                name == "mclf",
                key,
                v,
                "only mclf has a heading sign to set (mclf_paper's is the "
                "paper's, -1, by definition; kanayama_v's is +1)",
            )
            _require(v in (CORRECTED, PAPER), key, v, "must be 1 (corrected) or -1 (the paper's sign)")
        elif field_name in ("q", "q_final"):
            spec = schema[f"tvlqr.{field_name}"]
            _require(isinstance(v, tuple), key, v, spec.refusal())
            check(spec, v, key)
        elif not isinstance(v, tuple):  # every other gain of a built-in is a number > 0
            section_key = BUILTIN_GAIN_KEYS.get(name, {}).get(field_name)
            check(schema[section_key] if section_key else _POSITIVE, v, key)


def _section_value(cfg: Config, key: str):
    if key == "tracker.heading_sign":  # the section's word, the gain's sign
        return CORRECTED if cfg.tracker.heading_sign == "corrected" else PAPER
    return value(cfg, key)


def _section_gains(cfg: Config) -> dict:
    """Name → gains of every built-in from the section keys of `schema.BUILTIN_GAIN_KEYS`
    (`[clf]`, `[tracker]` (all three trackers' k_y and k_theta, mclf's and mclf_paper's
    lookahead and closeness), `[tvlqr]`, `[vector_field]`, `[pure_pursuit]`, `[kanayama]`)."""
    out = {}
    for name, ctrl in CONTROLLERS.items():  # a built-in with no section entry: its own defaults
        fields = BUILTIN_GAIN_KEYS.get(name, {})
        out[name] = (
            ctrl.gains._replace(**{f: _section_value(cfg, k) for f, k in fields.items()}) if fields else ctrl.gains
        )
    return out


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
            _fail(
                f"gains.{ctrl.name}.{k}",
                v,
                f"unknown gain; {ctrl.name} has "
                f"{', '.join(fields) if fields else 'no named gains (its gains are not a NamedTuple or dict)'}",
            )
        old = g[k] if isinstance(g, dict) else getattr(g, k)
        n_old = len(old) if isinstance(old, (tuple, list)) else None
        n_new = len(v) if isinstance(v, tuple) else None
        if n_old != n_new:
            _fail(
                f"gains.{ctrl.name}.{k}",
                list(v) if n_new else v,
                f"must be {f'a list of {n_old} numbers' if n_old else 'a number'} (as its default {old!r})",
            )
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
