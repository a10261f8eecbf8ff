"""Configuration: the schema of every key, parsing, validation and the controllers' gains.

A configuration is a `Config`, nested frozen dataclasses with a default for every key.  It is
the edge where user input becomes parameters: every value is checked before any work starts,
and a bad one raises `ConfigError` naming the key, the value and what is allowed (the command
line turns that into one line and exit 2).

    schema       the dataclasses and, for every key, its type, default, bounds and meaning
    parse        TOML files, dicts and `--set` overrides into a `Config` (types, unknown keys)
    rules        `validate`: every key within its bounds, then the rules between keys
    controllers  the built-ins' gains from the sections, a user's controllers, `[gains.NAME]`
    reference    the configuration reference page, written from the schema
"""

from ..errors import ConfigError
from .basin import MAX_STARTS, BasinConfig, basin_config, load_basin
from .controllers import builtin_gains, check_builtin_gains, user_controllers
from .parse import from_dict, known_keys, load_toml, merge, overrides_dict, parse_override, read_toml, with_overrides
from .reference import reference_markdown
from .rules import refuse_start_file, validate
from .schema import (
    BUILTIN_GAIN_KEYS,
    CLF_CONTROLLERS,
    GAINS,
    LIMITS,
    MAX_STEPS,
    SEED_MAX,
    ClfConfig,
    Config,
    DisturbanceConfig,
    KanayamaConfig,
    Key,
    OrbitConfig,
    PlannerConfig,
    PurePursuitConfig,
    StartConfig,
    TrackerConfig,
    TvlqrConfig,
    VectorFieldConfig,
    VehicleConfig,
    WindConfig,
    group_name,
    keys,
)

__all__ = [
    "MAX_STARTS",
    "BasinConfig",
    "basin_config",
    "load_basin",
    "BUILTIN_GAIN_KEYS",
    "CLF_CONTROLLERS",
    "GAINS",
    "LIMITS",
    "MAX_STEPS",
    "SEED_MAX",
    "ClfConfig",
    "Config",
    "ConfigError",
    "DisturbanceConfig",
    "KanayamaConfig",
    "Key",
    "OrbitConfig",
    "PlannerConfig",
    "PurePursuitConfig",
    "StartConfig",
    "TrackerConfig",
    "TvlqrConfig",
    "VectorFieldConfig",
    "VehicleConfig",
    "WindConfig",
    "builtin_gains",
    "check_builtin_gains",
    "from_dict",
    "group_name",
    "keys",
    "known_keys",
    "load_toml",
    "merge",
    "overrides_dict",
    "parse_override",
    "read_toml",
    "reference_markdown",
    "refuse_start_file",
    "user_controllers",
    "validate",
    "with_overrides",
]
