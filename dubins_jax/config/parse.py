"""Reading a configuration: TOML files, nested dicts and `--set` overrides into a `Config`.

Parsing checks what a value is, not where it lies: unknown keys and wrong types are refused
here (`ConfigError` naming the key), each value converted to its key's type (integer fields
take integers, an integral float such as 64.0 too); the bounds and the rules between keys
are `rules.validate`'s, run once on the whole configuration after every override, so the
order of `--set` flags never decides whether a config is accepted.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib

from ..errors import ConfigError
from ..starts import read_starts, resolve
from .rules import validate
from .schema import SECTIONS, Config, type_name


def _fail(name, value, allowed):
    raise ConfigError(f"{name} = {value!r}: {allowed}")


# ---------------------------------------------------------------- type coercion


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


_TYPES = {
    "number": _as_float,
    "integer": _as_int,
    "string": _as_str,
    "boolean": _as_bool,
    "list of strings": _as_str_list,
}


def _converter(section_cls, key):
    """The converter of a section's field, by its schema type (`schema.type_name`)."""
    default = getattr(section_cls(), key)
    kind = type_name(default, key)
    return _as_vector(len(default)) if kind.endswith(" numbers") else _TYPES[kind]


# ---------------------------------------------------------------- tables


def _section(name: str, cls, value: dict, base):
    """A section's dataclass from a table: unknown keys and wrong types are errors; a
    nested section (disturbance.wind) is a table or dotted keys ("wind.mean")."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    nested = {f.name: f.default_factory for f in fields.values() if f.default_factory is not dataclasses.MISSING}
    out: dict = {}
    subs: dict = {}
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


def from_dict(data: dict, *, base: Config | None = None, check: bool = True) -> Config:
    """Build a `Config` from a nested dict (unknown keys and wrong types are errors) and,
    unless `check` is false, validate the whole of it (`validate`)."""
    base = base or Config()
    top = {}
    sections: dict = {name: {} for name in SECTIONS}
    gains = base.gains
    for key, value in data.items():
        if key in SECTIONS:
            if not isinstance(value, dict):
                _fail(key, value, "must be a table of keys")
            sections[key] = value
        elif key == "gains":
            gains = _gains_table(value, gains)
        elif key in {f.name for f in dataclasses.fields(Config)} and key != "folder":
            top[key] = _converter(Config, key)(key, value)
        else:
            _fail(
                key,
                value,
                "unknown key; see the configuration reference (docs/reference/configuration.md) for the keys",
            )
    replaced = {name: _section(name, SECTIONS[name], sections[name], getattr(base, name)) for name in SECTIONS}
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
        if f.name in SECTIONS:
            keys |= walk(f"{f.name}.", SECTIONS[f.name])
        elif f.name != "gains":
            keys.add(f.name)
    return keys


# ---------------------------------------------------------------- --set overrides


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
        raise ConfigError(
            f"--set {key} = {raw!r}: KEY must be 'key', 'section.key' or "
            "'section.table.key' (disturbance.wind.mean, gains.NAME.k)"
        )
    if len(parts) == 3:
        return {parts[0]: {parts[1]: {parts[2]: value}}}
    return {parts[0]: {parts[1]: value}} if len(parts) == 2 else {parts[0]: value}


def overrides_dict(overrides: list[str]) -> dict:
    """`--set` overrides merged in order (a later flag wins) into one nested dict."""
    data: dict = {}
    for text in overrides:
        data = merge(data, parse_override(text))
    return data


def with_overrides(cfg: Config, overrides: list[str], *, check: bool = True) -> Config:
    """Apply every `--set` override first, then validate the result once."""
    return from_dict(overrides_dict(overrides), base=cfg, check=check)


# ---------------------------------------------------------------- files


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
        raise ConfigError(
            f"config file {str(path)!r}: is not UTF-8 text (byte 0x{err.object[err.start]:02x} "
            f"at offset {err.start}); TOML files must be UTF-8"
        ) from None


def load_toml(path, *, allow_grid: bool = False, overrides=(), check: bool = True):
    """Read a TOML config file (every key optional) into a validated `Config`.

    `overrides` (`--set` texts) are applied on top of the file before the one validation;
    `check=False` skips it (a sweep validates each cell instead of its base).
    With `allow_grid`, an optional `[grid]` table (dotted config keys → lists of values,
    used by `dubins-jax sweep`) is split off and returned too: (Config, grid dict).
    """
    data = read_toml(path)
    data.pop("basin", None)  # the grid of `dubins-jax basin` (`config.basin`); the rest is a study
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
