"""MkDocs hooks of the documentation site (``hooks:`` in mkdocs.yml).

* The notebooks stay in ``notebooks/`` at the repository root: :func:`on_files` adds them (and
  ``notebooks/README.md``) to the site as if they lay under ``docs/notebooks/``, so mkdocs-jupyter
  renders them without a copy or a symlink.
* ``docs/cli.md`` holds a marker that :func:`on_page_markdown` replaces by a reference of every
  ``jaxfilm`` subcommand, generated from :func:`jaxfilm.cli.build_parser`.

Everything read here lies inside the repository.
"""

from __future__ import annotations

import argparse
import pathlib

from mkdocs.plugins import event_priority
from mkdocs.structure.files import File

ROOT = pathlib.Path(__file__).resolve().parents[2]
NOTEBOOKS = ROOT / "notebooks"
CLI_MARKER = "<!-- cli-reference -->"


@event_priority(100)  # before mkdocs-jupyter's on_files, which wraps the .ipynb files
def on_files(files, config):
    for path in sorted(NOTEBOOKS.glob("*.ipynb")) + [NOTEBOOKS / "README.md"]:
        files.append(File(f"notebooks/{path.name}", src_dir=str(ROOT),
                          dest_dir=config["site_dir"],
                          use_directory_urls=config["use_directory_urls"]))
    return files


def on_page_markdown(markdown, page, config, files):
    if CLI_MARKER in markdown:
        from jaxfilm.cli import build_parser

        markdown = markdown.replace(CLI_MARKER, cli_reference(build_parser()))
    return markdown


def _cell(text) -> str:
    """Text for a Markdown table cell: one line, no raw HTML, no column breaks."""
    text = str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    return text.replace("|", "\\|").replace("\n", " ")


def _help(action: argparse.Action, prog: str) -> str:
    """The help text as argparse prints it (``%(default)s`` and the like expanded)."""
    if not action.help:
        return ""
    try:
        return action.help % {**vars(action), "prog": prog}
    except (KeyError, TypeError, ValueError):
        return action.help


def _argument(action: argparse.Action) -> str:
    if not action.option_strings:
        return f"`{action.metavar or action.dest}`"
    names = ", ".join(action.option_strings)
    if action.nargs == 0:
        return f"`{names}`"
    if action.choices:
        return f"`{names} {{{','.join(map(str, action.choices))}}}`"
    meta = action.metavar or action.dest.upper()
    meta = " ".join(meta) if isinstance(meta, tuple) else meta
    return f"`{names} {meta}`"


def _default(action: argparse.Action) -> str:
    if action.nargs == 0 or action.default in (None, argparse.SUPPRESS):
        return ""
    d = action.default
    return f"`{' '.join(map(str, d)) if isinstance(d, (tuple, list)) else d}`"


def _table(actions, prog: str) -> list[str]:
    rows = [a for a in actions
            if not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction))]
    if not rows:
        return []
    return (["| argument | default | meaning |", "|---|---|---|"]
            + [f"| {_argument(a)} | {_default(a)} | {_cell(_help(a, prog))} |" for a in rows]
            + [""])


def _usage(p: argparse.ArgumentParser) -> list[str]:
    p.formatter_class = lambda prog: argparse.HelpFormatter(prog, width=92)  # not the terminal's
    return ["```text", p.format_usage().strip(), "```", ""]


def cli_reference(parser: argparse.ArgumentParser) -> str:
    """Markdown for the ``jaxfilm`` command: its own options, a list of the subcommands, and
    for each what it does, its usage line and a table of its arguments."""
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {a.dest: a.help for a in sub._choices_actions}
    out = [_cell(parser.description or ""), ""]
    out += _usage(parser) + _table(parser._actions, parser.prog)
    out += ["| subcommand | what it does |", "|---|---|"]
    out += [f"| [`{name}`](#jaxfilm-{name}) | {_cell(helps.get(name) or '')} |"
            for name in sub.choices]
    out.append("")
    for name, p in sub.choices.items():
        out += [f"## `jaxfilm {name}` {{ #jaxfilm-{name} }}", "",
                _cell(p.description or helps.get(name) or ""), ""]
        out += _usage(p) + _table(p._actions, p.prog)
    return "\n".join(out)
