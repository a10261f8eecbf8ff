"""MkDocs hooks: pages generated from the code at build time, and the study figures.

Nothing this file produces is committed, so the generated pages cannot drift from the code:

- `reference/cli.md` holds the marker `<!-- generated:cli -->`, replaced by every command of
  `dubins_jax.cli.build_parser()` (its usage, description and a table of its arguments);
- `reference/configuration.md` holds `<!-- generated:config -->`, replaced by
  `dubins_jax.config.reference_markdown()`, written from the configuration schema (every key's
  type, default, bounds and meaning);
- the PNGs of `studies/figures/` are served as `figures/<name>.png` (a page in `findings/`
  links them as `../figures/<name>.png`), without a second copy in `docs/`.
"""

from __future__ import annotations

import argparse
import html
import re
import sys
from pathlib import Path

from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ROOT / "studies" / "figures"
CLI_MARKER = "<!-- generated:cli -->"
CONFIG_MARKER = "<!-- generated:config -->"


def _import_checkout():
    # Document this checkout, not whatever version of the package is installed.
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))


# --- the study figures -------------------------------------------------------------------


def on_files(files, config):
    for png in sorted(FIGURES.glob("*.png")):
        files.append(
            File(
                f"figures/{png.name}",
                src_dir=str(FIGURES.parent),
                dest_dir=config["site_dir"],
                use_directory_urls=config["use_directory_urls"],
            )
        )
    return files


# --- generated pages ---------------------------------------------------------------------


_AUTOREF = re.compile(r"<autoref (?P<attrs>[^>]*)>(?P<title>.*?)</autoref>", re.S)
_IDENTIFIER = re.compile(r'identifier="(?P<id>[^"]*)"')


def _keep_brackets(match):
    """Bracketed notation in a docstring, such as `[ξ_v, ξ_r] [ξ_wx, ξ_wy]`, reads as a Markdown
    reference link; a name with spaces or commas is no Python object, so give the text back."""
    found = _IDENTIFIER.search(match["attrs"])
    identifier = html.unescape(found["id"]) if found else ""
    if not identifier or re.fullmatch(r"[\w.]+", identifier):
        return match[0]
    title = match["title"]
    return f"[{title}]" if html.unescape(title) == identifier else f"[{title}] [{html.escape(identifier)}]"


def on_page_content(content, page, config, files):
    return _AUTOREF.sub(_keep_brackets, content)


def on_page_markdown(markdown, page, config, files):
    if CLI_MARKER in markdown:
        markdown = markdown.replace(CLI_MARKER, cli_markdown())
    if CONFIG_MARKER in markdown:
        markdown = markdown.replace(CONFIG_MARKER, config_markdown())
    return markdown


def _cell(text) -> str:
    """Text for one Markdown table cell."""
    text = html.escape(" ".join(str(text).split()), quote=False)
    for c in "|*_[]":
        text = text.replace(c, "\\" + c)
    return text


def _subcommands(parser: argparse.ArgumentParser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._choices_actions}
            for name, sub in action.choices.items():
                yield name, sub, helps.get(name)


def _argument_rows(parser: argparse.ArgumentParser):
    formatter = parser._get_formatter()
    for action in parser._actions:
        if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        if action.option_strings:
            name = ", ".join(f"`{o}`" for o in action.option_strings)
            if action.nargs != 0 and action.choices is None:
                metavar = formatter._format_args(action, action.dest.upper())
                name += f" `{metavar}`"
        else:
            name = f"`{action.metavar or action.dest}`"
        if action.choices is not None and not isinstance(action.choices, dict):
            value = " \\| ".join(f"`{c}`" for c in action.choices)
        else:
            value = ""
        default = action.default
        if default is None or default is argparse.SUPPRESS or default is False or default == [] or action.nargs == 0:
            default = ""
        else:
            default = f"`{default}`"
        if action.required:
            default = "required"
        help_text = formatter._expand_help(action) if action.help else ""
        yield name, value, default, help_text


def cli_markdown() -> str:
    _import_checkout()
    from dubins_jax.cli import build_parser

    parser = build_parser()
    out = [f"```text\n{parser.format_usage().strip()}\n```", ""]
    top = list(_argument_rows(parser))
    if top:
        out += ["| option | values | default | what |", "| --- | --- | --- | --- |"]
        out += [f"| {n} | {v} | {d} | {_cell(h)} |" for n, v, d, h in top]
        out.append("")
    for _name, sub, help_text in _subcommands(parser):
        out += [f"## `{sub.prog}`", ""]
        if help_text:
            out += [_cell(help_text[:1].upper() + help_text[1:]) + ".", ""]
        if sub.description:
            out += [sub.description.strip(), ""]
        out += ["```text", sub.format_usage().strip().removeprefix("usage: "), "```", ""]
        rows = list(_argument_rows(sub))
        if rows:
            out += ["| argument | values | default | what |", "| --- | --- | --- | --- |"]
            out += [f"| {n} | {v} | {d} | {_cell(h)} |" for n, v, d, h in rows]
            out.append("")
        if sub.epilog:
            out += [sub.epilog.strip(), ""]
    return "\n".join(out)


def config_markdown() -> str:
    _import_checkout()
    from dubins_jax.config import reference_markdown

    return reference_markdown()
