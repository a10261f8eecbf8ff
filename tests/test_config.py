"""The configuration package by unit: the schema describes every key, its defaults are the
dataclasses', every documented bound is the one enforced, the reference names every key, and
parsing and validation round-trip a configuration."""

import ast
import dataclasses
import json
import math
import re
from pathlib import Path

import pytest

from dubins_jax import config
from dubins_jax.config import (
    BUILTIN_GAIN_KEYS,
    GAINS,
    Config,
    ConfigError,
    builtin_gains,
    from_dict,
    keys,
    known_keys,
    load_toml,
    reference_markdown,
    validate,
    with_overrides,
)
from dubins_jax.config.schema import type_name, value
from dubins_jax.controllers import CONTROLLERS
from dubins_jax.sweep import make_grid

KEYS = keys()


NUMBERS = [k for k in KEYS.values() if k.numeric]


BOUNDED = [k for k in NUMBERS if k.lo is not None or k.hi is not None]


# Keys whose value, though within its own bounds, a rule between keys would refuse in the
# default configuration: the keys set with it so that the rule holds.
CONTEXT = {
    "horizon": lambda v: {"dt": v},  # at least one step of dt
    "dt": lambda v: {"horizon": v},  # at most MAX_STEPS steps
    "disturbance.actuator_delay": lambda v: {"dt": 0.001},  # fewer steps than the horizon's
    "vehicle.speed": lambda v: {"controllers": ["mclf"]},  # clf.a < min(u_max, v/R) = 0 otherwise
}


def _nested(flat: dict) -> dict:
    out: dict = {}
    for name, v in flat.items():
        *sections, last = name.split(".")
        table = out
        for s in sections:
            table = table.setdefault(s, {})
        table[last] = v
    return out


def _with(spec, v, element: bool, context: bool = False):
    """The configuration dict setting `spec`'s key to `v` (its first number only, when
    `element` and the key is a list), with `context` what keeps the rules between keys
    satisfied."""
    more = CONTEXT.get(spec.name, lambda _: {})(v) if context else {}
    if element:
        v = (v, *spec.default[1:])
    return _nested({spec.name: v, **more})


def _refused(spec, data):
    with pytest.raises(ConfigError) as err:
        from_dict(data)
    assert str(err.value).startswith(f"{spec.name} = "), str(err.value)
    assert spec.refusal() in str(err.value)


def _outside(spec):
    """Values just outside `spec`'s bounds."""
    out = []
    if spec.lo is not None:
        if spec.type == "integer":
            out.append(spec.lo - 1)
        else:
            out.append(spec.lo if spec.lo_open else math.nextafter(spec.lo, -math.inf))
    if spec.hi is not None:
        out.append(spec.hi + 1 if spec.type == "integer" else math.nextafter(spec.hi, math.inf))
    return out


def _inside(spec):
    """Values at `spec`'s bounds, or just inside an open one."""
    out = []
    if spec.lo is not None:
        out.append(math.nextafter(spec.lo, math.inf) if spec.lo_open else spec.lo)
    if spec.hi is not None:
        out.append(spec.hi)
    return out


def test_the_schema_describes_every_key_that_parsing_accepts():
    # known_keys() also lists `folder`, the config file's folder, which no file or flag can set.
    assert set(KEYS) == known_keys() - {"folder"}
    with pytest.raises(ConfigError, match="^folder = 'x': unknown key"):
        from_dict({"folder": "x"})
    assert all(k.doc.strip() for k in KEYS.values()), [k.name for k in KEYS.values() if not k.doc.strip()]


def test_every_documented_default_and_type_is_the_dataclass_one():
    cfg = Config()
    for name, spec in KEYS.items():
        assert spec.name == name
        assert spec.default == value(cfg, name) and type(spec.default) is type(value(cfg, name)), name
        assert spec.type == type_name(spec.default, name.rpartition(".")[2]), name


def test_every_string_key_with_choices_has_its_default_among_them():
    for spec in KEYS.values():
        if spec.choices:
            assert spec.type == "string" and spec.default in spec.choices, spec.name


def test_the_integer_limits_are_the_schema_bounds():
    for name, hi in config.LIMITS.items():
        assert KEYS[name].type == "integer" and KEYS[name].hi == hi, name
    assert KEYS["seed"].hi == config.SEED_MAX


def test_the_builtin_gain_table_covers_every_builtin_and_gain():
    # the eight built-ins of 0.1, set by the older sections too (a newer one needs no entry)
    assert (
        set(BUILTIN_GAIN_KEYS)
        == {"clf", "open_loop", "mclf", "mclf_paper", "tvlqr", "vector_field", "pure_pursuit", "kanayama_v"}
        <= set(CONTROLLERS)
    )
    for name, fields in BUILTIN_GAIN_KEYS.items():
        gains = CONTROLLERS[name].gains
        names = set(getattr(gains, "_fields", ()))
        unset = {"heading_sign"} if name == "mclf_paper" else set()  # the paper's sign, by definition
        assert set(fields) == names - unset, name
        assert all(k in KEYS for k in fields.values()), name


@pytest.mark.parametrize("name,field", [(n, f) for n, fs in BUILTIN_GAIN_KEYS.items() for f in fs])
def test_each_builtin_gain_comes_from_its_section_key_and_gains_name_goes_on_top(name, field):
    key = BUILTIN_GAIN_KEYS[name][field]
    spec = KEYS[key]
    if field == "heading_sign":
        section, gain = "paper", 1.0
    elif spec.type == "integer":
        section, gain = 7, 9.0
    elif spec.type.endswith(" numbers"):
        section, gain = (3.0, 4.0, 5.0), (6.0, 7.0, 8.0)
    else:
        section, gain = 0.125, 0.25
    cfg = from_dict(_nested({key: section}), check=False)
    want = -1.0 if field == "heading_sign" else section
    assert getattr(builtin_gains(cfg)[name], field) == want
    cfg = from_dict(_nested({key: section, f"gains.{name}.{field}": gain}), check=False)
    assert getattr(builtin_gains(cfg)[name], field) == gain


@pytest.mark.parametrize("spec", BOUNDED, ids=lambda s: s.name)
def test_a_value_just_outside_a_bound_is_refused_naming_the_key(spec):
    element = spec.type.endswith(" numbers")
    for v in _outside(spec):
        _refused(spec, _with(spec, v, element))


@pytest.mark.parametrize("spec", BOUNDED, ids=lambda s: s.name)
def test_a_value_at_a_bound_is_accepted(spec):
    element = spec.type.endswith(" numbers")
    for v in _inside(spec):
        cfg = from_dict(_with(spec, v, element, context=True))
        got = value(cfg, spec.name)
        assert (got[0] if element else got) == v


@pytest.mark.parametrize("spec", [k for k in NUMBERS if k.type != "integer"], ids=lambda s: s.name)
def test_every_number_must_be_finite(spec):
    element = spec.type != "number"
    for v in (math.inf, -math.inf):
        _refused(spec, _with(spec, v, element))


@pytest.mark.parametrize("spec", [k for k in KEYS.values() if k.choices], ids=lambda s: s.name)
def test_a_string_key_takes_exactly_its_choices(spec):
    for choice in spec.choices:
        assert value(from_dict(_nested({spec.name: choice})), spec.name) == choice
    _refused(spec, _nested({spec.name: "nonsense"}))


def test_each_refusal_message_is_written_from_its_bounds():
    # The messages users read, for each kind of bound.
    assert KEYS["vehicle.speed"].refusal() == "must be a finite number > 0"
    assert KEYS["disturbance.scale"].refusal() == "must be a finite number ≥ 0"
    assert KEYS["samples"].refusal() == "must be an integer in [1, 2,147,483,647]"
    assert KEYS["disturbance.start_sigma"].refusal() == "must be 3 finite numbers ≥ 0"
    assert KEYS["disturbance.wind.mean"].refusal() == "must be 2 finite numbers"
    assert KEYS["planner.method"].refusal() == "must be 'shooting', 'dense' or 'exact'"
    assert KEYS["clf.a"].refusal() == "must be a finite number"


def test_a_builtin_gain_is_held_to_its_section_keys_bounds():
    with pytest.raises(ConfigError, match=r"^gains\.mclf\.closeness = -1\.0: must be a finite number > 0$"):
        from_dict({"gains": {"mclf": {"closeness": -1}}})
    with pytest.raises(ConfigError, match=r"^gains\.mclf\.lookahead = 1001\.0: must be an integer in \[0, 1,000\]$"):
        from_dict({"gains": {"mclf": {"lookahead": 1001}}})
    with pytest.raises(ConfigError, match=r"^gains\.tvlqr\.q = \[1\.0, -1\.0, 1\.0\]: must be 3 finite numbers >= 0$"):
        from_dict({"gains": {"tvlqr": {"q": [1, -1, 1]}}})


def test_the_rules_between_keys_apply_only_where_they_do():
    from_dict({"clf": {"a": 0.9}, "controllers": ["mclf"]})  # no clf: clf.a only finite
    with pytest.raises(ConfigError, match=r"^clf\.a = 0\.9: must satisfy -u_max <= a < min\(u_max, v/R\)"):
        from_dict({"clf": {"a": 0.9}})
    with pytest.raises(ConfigError, match=r"^gains\.clf\.a = 0\.9: must satisfy"):
        from_dict({"gains": {"clf": {"a": 0.9}}})
    from_dict({"pure_pursuit": {"distance": 100.0}})  # pure_pursuit does not run
    with pytest.raises(ConfigError, match=r"^pure_pursuit\.distance = 100\.0: must be > 0 and at most"):
        from_dict({"pure_pursuit": {"distance": 100.0}, "controllers": ["pure_pursuit"]})
    from_dict({"vehicle": {"v_min": 3.0}})  # no speed authority
    with pytest.raises(ConfigError, match=r"^vehicle\.v_min = 3\.0: must satisfy 0 < v_min <= speed"):
        from_dict({"vehicle": {"v_min": 3.0, "speed_authority": True}})
    with pytest.raises(ConfigError, match=r"^disturbance\.actuator_delay = 1200: must be fewer steps than the horizon"):
        from_dict({"disturbance": {"actuator_delay": 1200}})
    with pytest.raises(ConfigError, match=r"^horizon = 60\.0: must be at most 1,000,000 steps"):
        from_dict({"dt": 1e-5})


@pytest.mark.parametrize("what", ["speed", "turn_radius"])
def test_a_vehicle_sigma_that_would_make_the_true_value_negative_is_refused(what):
    # the bias is held above −1 by its bounds; σ at most (1 + bias)/3 (gaussian, P(negative)
    # ≤ 0.135%) or below (1 + bias)/√3 (uniform, never negative), after disturbance.scale
    name = f"disturbance.{what}_sigma"

    def cfg(**d):
        return from_dict({"disturbance": d})

    for sigma in (0.0, 0.05, 1 / 3):
        assert getattr(cfg(**{f"{what}_sigma": sigma}).disturbance, f"{what}_sigma") == sigma
    for d in (
        {f"{what}_sigma": 1.0},
        {f"{what}_sigma": 0.34},
        {f"{what}_sigma": 0.2, f"{what}_bias": -0.5},
        {f"{what}_sigma": 0.2, "scale": 2.0},
    ):
        with pytest.raises(ConfigError, match=rf"^{re.escape(name)} = .*: must satisfy σ.* ≤ \(1 \+ {what}_bias\)/3"):
            cfg(**d)
    cfg(**{f"{what}_sigma": 0.5, "kind": "uniform"})  # √3 · 0.5 < 1: never negative
    with pytest.raises(ConfigError, match=rf"^{re.escape(name)} = 0\.6: must satisfy σ < \(1 \+ {what}_bias\)/√3"):
        cfg(**{f"{what}_sigma": 0.6, "kind": "uniform"})


def test_validation_sees_the_whole_config_after_every_override():
    # Either order of the two flags gives the same accepted config.
    a = with_overrides(Config(), ["controllers=['pure_pursuit']", "pure_pursuit.distance=2.0"])
    b = with_overrides(Config(), ["pure_pursuit.distance=2.0", "controllers=['pure_pursuit']"])
    assert a == b
    with pytest.raises(ConfigError, match="pure_pursuit.distance"):
        with_overrides(Config(), ["tracker.window=1", "pure_pursuit.distance=1.0", "controllers=['pure_pursuit']"])


def test_parsing_converts_types_and_refuses_unknown_keys():
    cfg = from_dict({"samples": 64.0, "orbit": {"center": [1, 2]}, "disturbance": {"wind.mean": [0.5, 0]}})
    assert cfg.samples == 64 and type(cfg.samples) is int
    assert cfg.orbit.center == (1.0, 2.0) and cfg.disturbance.wind.mean == (0.5, 0.0)
    for data, words in [
        ({"samples": 64.5}, "samples = 64.5: must be an integer"),
        ({"dt": True}, "dt = True: must be a number"),
        ({"dt": math.nan}, "dt = nan: must not be NaN"),
        ({"orbit": {"center": [1]}}, "orbit.center = [1]: must be a list of 2 numbers"),
        ({"vehicle": {"wings": 2}}, "vehicle.wings = 2: unknown key; vehicle has"),
        ({"wings": 2}, "wings = 2: unknown key"),
        ({"controllers": "clf"}, "controllers = 'clf': must be a list of strings"),
    ]:
        with pytest.raises(ConfigError) as err:
            from_dict(data, check=False)
        assert str(err.value).startswith(words), str(err.value)


def test_parsing_does_not_check_ranges():
    cfg = from_dict({"vehicle": {"speed": -1.0}, "clf": {"a": 5.0}}, check=False)
    assert cfg.vehicle.speed == -1.0
    with pytest.raises(ConfigError, match=r"^vehicle\.speed = -1\.0"):
        validate(cfg)


def _unusual() -> Config:
    return from_dict(
        {
            "seed": 7,
            "samples": 12,
            "controllers": ["clf", "tvlqr", "pure_pursuit"],
            "vehicle": {"speed_authority": True, "v_min": 0.25},
            "start": {"nominal": [3.0, -1.0, 0.5]},
            "disturbance": {"kind": "uniform", "actuator_delay": 2, "wind": {"gust_sigma": [0.1, 0.2]}},
            "tracker": {"heading_sign": "paper", "lookahead": 0},
            "gains": {"tvlqr": {"q": [2, 2, 2]}, "pure_pursuit": {"distance": 1.0}},
            "planner": {"method": "exact", "allow_unconverged": True},
        }
    )


@pytest.mark.parametrize("make", [Config, _unusual], ids=["default", "unusual"])
def test_a_config_round_trips_through_its_dict_and_its_json(make):
    cfg = make()
    assert from_dict(cfg.to_dict()) == cfg
    assert from_dict(json.loads(cfg.to_json())) == cfg
    assert from_dict(cfg.to_dict()).to_json() == cfg.to_json()


def test_the_stored_dict_has_every_key_and_only_those():
    def flat(d, prefix=""):
        for k, v in d.items():
            if isinstance(v, dict) and k != "gains":
                yield from flat(v, f"{prefix}{k}.")
            else:
                yield prefix + k

    assert set(flat(Config().to_dict())) == set(KEYS) | {"gains"}


def test_the_reference_names_every_key_its_default_and_every_builtin_gain():
    md = reference_markdown()
    for name, spec in KEYS.items():
        row = next((line for line in md.splitlines() if line.startswith(f"| `{name}` |")), None)
        assert row is not None, name
        assert spec.type in row and spec.bounds().replace("_", "\\_") in row, row
    assert f"`{GAINS.name}`" in md
    for name, fields in BUILTIN_GAIN_KEYS.items():
        row = next(line for line in md.splitlines() if line.startswith(f"| `{name}` |"))
        assert all(f"`{f}` (`{k}`" in row for f, k in fields.items()), row


def test_the_package_init_only_re_exports():
    tree = ast.parse(Path(config.__file__).read_text())
    for node in tree.body:
        ok = (
            isinstance(node, (ast.Import, ast.ImportFrom))
            or (isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant))  # the docstring
            or (isinstance(node, ast.Assign) and [t.id for t in node.targets] == ["__all__"])
        )
        assert ok, ast.dump(node)[:200]
    assert all(hasattr(config, n) for n in config.__all__)


def test_the_package_exports_its_public_names():
    for name in [
        "Config",
        "VehicleConfig",
        "OrbitConfig",
        "StartConfig",
        "WindConfig",
        "DisturbanceConfig",
        "ClfConfig",
        "TrackerConfig",
        "TvlqrConfig",
        "VectorFieldConfig",
        "PurePursuitConfig",
        "KanayamaConfig",
        "PlannerConfig",
        "ConfigError",
        "SEED_MAX",
        "LIMITS",
        "MAX_STEPS",
        "CLF_CONTROLLERS",
        "merge",
        "from_dict",
        "known_keys",
        "parse_override",
        "overrides_dict",
        "with_overrides",
        "validate",
        "refuse_start_file",
        "group_name",
        "builtin_gains",
        "user_controllers",
        "read_toml",
        "load_toml",
    ]:
        assert hasattr(config, name), name
    from dubins_jax.errors import ConfigError as Original

    assert ConfigError is Original
    assert [f.name for f in dataclasses.fields(Config)][-2:] == ["gains", "folder"]


BAD = [
    ("disturbance.measurement_sigma", "[0.1, -0.1, 0]"),
    ("disturbance.measurement_sigma", "[0.1, 0.1]"),
    ("disturbance.speed_bias", "-1.0"),
    ("disturbance.speed_bias", "inf"),
    ("disturbance.speed_sigma", "-0.1"),
    ("disturbance.turn_radius_bias", "-2"),
    ("disturbance.turn_radius_sigma", "nan"),
    ("disturbance.actuator_delay", "-1"),
    ("disturbance.actuator_delay", "2.5"),
    ("disturbance.actuator_delay", "1200"),  # the whole horizon (60 s / 0.05)
    ("disturbance.actuator_tau", "-0.1"),
    ("disturbance.actuator_tau", "inf"),
    ("disturbance.wind.mean", "[0.1]"),
    ("disturbance.wind.mean", "[inf, 0]"),
    ("disturbance.wind.sigma", "[-0.1, 0]"),
    ("disturbance.wind.gust_sigma", "[0, -1]"),
    ("disturbance.wind.gust_tau", "0"),
    ("disturbance.wind.gust_tau", "-1"),
    ("disturbance.wind.gusts", "1"),  # no such key
]


@pytest.mark.parametrize("key,value", BAD)
def test_a_bad_field_disturbance_value_is_refused_naming_its_key(key, value):
    with pytest.raises(ConfigError) as err:
        with_overrides(Config(), [f"{key}={value}"])
    assert str(err.value).startswith(key), str(err.value)


@pytest.mark.parametrize(
    "bad, field",
    [
        ({"vehicle": {"speed_authority": 1}}, "vehicle.speed_authority"),
        # cross-field rules hold where they apply: v_min/v_max with speed authority,
        # the pure-pursuit distance when pure pursuit runs
        ({"vehicle": {"v_min": 1.5, "speed_authority": True}}, "vehicle.v_min"),
        ({"vehicle": {"v_max": 0.5, "speed_authority": True}}, "vehicle.v_max"),
        ({"tvlqr": {"r": 0.0}}, "tvlqr.r"),
        ({"tvlqr": {"q": [1.0, -1.0, 1.0]}}, "tvlqr.q"),
        ({"vector_field": {"k_orbit": 0.0}}, "vector_field.k_orbit"),
        ({"pure_pursuit": {"distance": 50.0}, "controllers": ["pure_pursuit"]}, "pure_pursuit.distance"),
        ({"kanayama": {"k_x": -1.0}}, "kanayama.k_x"),
    ],
)
def test_bad_comparison_settings_name_the_field(bad, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        from_dict(bad)


def test_overrides_are_applied_first_and_validated_once_where_rules_apply(tmp_path):
    assert from_dict({"dt": 0.01}).dt == 0.01  # pure pursuit does not run
    with pytest.raises(ConfigError, match="pure_pursuit.distance"):
        from_dict({"dt": 0.01, "controllers": ["pure_pursuit"]})
    assert from_dict({"vehicle": {"speed": 0.4}}).vehicle.speed == 0.4  # no speed authority
    with pytest.raises(ConfigError, match="vehicle.v_min"):
        from_dict({"vehicle": {"speed": 0.4, "speed_authority": True}})
    sets = ["vehicle.speed_authority=true", "vehicle.speed=3.0", "vehicle.v_max=4.0"]
    a, b = with_overrides(Config(), sets), with_overrides(Config(), sets[::-1])
    assert a == b and a.vehicle.v_max == 4.0
    cfg = tmp_path / "pp.toml"
    cfg.write_text('dt = 0.01\ncontrollers = ["pure_pursuit"]\n')
    assert load_toml(cfg, overrides=["pure_pursuit.distance=0.5"]).pure_pursuit.distance == 0.5


README = Path(__file__).resolve().parents[1] / "README.md"


SECTIONS = (
    "vehicle",
    "orbit",
    "start",
    "disturbance",
    "clf",
    "tracker",
    "tvlqr",
    "vector_field",
    "pure_pursuit",
    "kanayama",
    "planner",
)


def test_readme_example_config_is_complete_and_gives_the_defaults(tmp_path):
    block = re.search(r"<!-- example-config -->\s*```toml\n(.*?)```", README.read_text(), re.S)
    assert block, "README lost its complete example config"
    text = block.group(1)
    p = tmp_path / "example.toml"
    p.write_text(text)
    cfg, grid = load_toml(p, allow_grid=True)
    assert cfg == Config()
    g = make_grid(grid, [])
    assert g.keys == ("seed", "vehicle.turn_radius", "tracker.lookahead") and len(g.cells()) == 8
    # every key is written out, each once
    written = set()
    section = ""
    for line in text.splitlines():
        line = line.split("#")[0].strip()
        if line.startswith("["):
            section = line.strip("[]")
        elif "=" in line and not section.startswith("grid"):
            key = line.split("=")[0].strip()
            name = f"{section}.{key}" if section else key
            assert name not in written, name
            written.add(name)
    # every key written is a configuration key, and every section is there (a key added since
    # belongs in this example too: its default is checked above once it is written out)
    assert written <= known_keys(), written - known_keys()
    assert {k.split(".")[0] for k in written} >= set(SECTIONS) | {
        "seed",
        "samples",
        "horizon",
        "dt",
        "delta",
        "controllers",
    }
    # a study file without the grid, and refused with it
    with pytest.raises(ConfigError, match="sweep"):
        load_toml(p)
    p.write_text(text.split("# sweeps only")[0])
    assert load_toml(p) == Config()
