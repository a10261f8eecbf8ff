"""The configuration reference page, written from the schema (`reference_markdown`).

The documentation build (`docs/hooks.py`) puts it into `docs/reference/configuration.md`, so
the keys, types, defaults and bounds on the page are those the code declares and enforces.
"""

from __future__ import annotations

import inspect
import json
import math
import re

from .schema import BUILTIN_GAIN_KEYS, GAINS, MAX_STEPS, Config, Key, keys, value

_CODE = re.compile(r"(`[^`]*`|\[[^\]]*\]\([^)]*\))")  # code spans and links, written as they are


def _cell(text: str) -> str:
    """Text for one Markdown table cell: `|`, `*` and `_` escaped outside code spans and links."""
    parts = _CODE.split(" ".join(str(text).split()))
    for i in range(0, len(parts), 2):
        for c in "|*_":
            parts[i] = parts[i].replace(c, "\\" + c)
    return "".join(parts)


def _toml(v) -> str:
    """A default as it is written in a TOML file."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, float) and math.isfinite(v) and v == int(v) and abs(v) < 1e6:
        return f"{v:.1f}"
    return repr(v)


def _bounds(spec: Key) -> str:
    return "; ".join(filter(None, [spec.bounds(), spec.rule]))


def _table(specs) -> list[str]:
    out = ["| key | type | default | bounds | what |", "| --- | --- | --- | --- | --- |"]
    for s in specs:
        out.append(f"| `{s.name}` | {s.type} | `{_toml(s.default)}` | {_cell(_bounds(s))} | {_cell(s.doc)} |")
    return out


def _gain_fields(name: str) -> str:
    fields = BUILTIN_GAIN_KEYS[name]
    words = []
    for f, k in fields.items():
        extra = "; 1 corrected or −1 the paper's" if f == "heading_sign" else ""
        words.append(f"`{f}` (`{k}`{extra})")
    return ", ".join(words) or "none"


def reference_markdown() -> str:
    """Every configuration key in Markdown: a table per section (key, type, default, bounds,
    what it is), then `[gains.NAME]` and the fields of each built-in's gains."""
    sections: dict[str, list[Key]] = {}
    for spec in keys().values():
        sections.setdefault(spec.name.rpartition(".")[0], []).append(spec)
    intro = (
        "A number is always finite (NaN and ±inf are refused); an integer key takes an integral "
        'float too (64.0); a bound with a condition ("when `clf` runs") is checked only then. '
        f"A run has at most {MAX_STEPS:,} steps (`horizon / dt`)."
    )
    out = [intro, ""]
    for name, specs in sections.items():
        doc = inspect.getdoc(type(value(Config(), name)) if name else Config) or ""
        out += [f"### {f'`[{name}]`' if name else 'Top level'}", "", _cell(doc), ""] + _table(specs) + [""]
    gains = (
        f"`{GAINS.name}` ({GAINS.type}; default: the controller's own): {_cell(GAINS.doc)}. "
        f"Checked: {_cell(GAINS.rule)}."
    )
    out += [
        "### `[gains.NAME]`",
        "",
        gains,
        "",
        "| controller | its gains (the section key each stands for) |",
        "| --- | --- |",
    ]
    out += [f"| `{name}` | {_gain_fields(name)} |" for name in BUILTIN_GAIN_KEYS]
    return "\n".join(out) + "\n"
