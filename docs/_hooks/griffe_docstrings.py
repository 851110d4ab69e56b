"""Griffe extension for the API reference (mkdocs.yml, mkdocstrings ``extensions``).

jaxfilm's docstrings are plain text with a few reStructuredText habits. Before mkdocstrings
renders them as Markdown, this extension

* turns the roles ``:func:`name```, ``:class:`name```, ``:mod:`name```, ... into links to
  the object's entry in the reference where that entry exists, else into code;
* turns lines ``name: text`` that document a member or parameter of the object (the
  ``x: (S, 3) positions.`` lines of the state classes) into a list, one item per name;
* turns the reStructuredText ``::`` before a literal block into ``:`` (the indented block
  after it is a code block in Markdown already).

The source files are not changed.
"""

from __future__ import annotations

import re

import griffe

_ROLE = re.compile(r":(?:py:)?(?:func|class|mod|meth|attr|data|obj|exc|const):`~?([^`]+)`")
_ITEM = re.compile(r"^([a-z_][a-z0-9_]*(?:, [a-z_][a-z0-9_]*)*): (?=\S)")


def _lookup(root: griffe.Object, path: str):
    obj = root
    for part in path.split("."):
        try:
            obj = obj.members[part]
        except (KeyError, AttributeError):
            return None
    return obj


def _rendered(obj) -> str | None:
    """The path under which the reference shows ``obj``, or None where it shows nothing."""
    try:
        target = obj.final_target if obj.is_alias else obj
    except griffe.AliasResolutionError:
        return None
    path = target.path
    if not path.startswith("jaxfilm") or path.startswith(("jaxfilm.cli", "jaxfilm.__main__")):
        return None
    chain, o = [], target
    while o is not None:
        chain.append(o)
        o = o.parent
    for o in chain[:-1]:                       # the package itself is always shown
        if o.name.startswith("_") or (not o.is_module and not o.has_docstring):
            return None
    return path


def _resolve(obj: griffe.Object, name: str) -> str | None:
    pkg = obj.package
    scopes = [obj] + [p for p in _parents(obj)]
    for scope in scopes:
        found = _lookup(scope, name)
        if found is not None:
            return _rendered(found)
    if name.startswith("jaxfilm."):
        found = _lookup(pkg, name[len("jaxfilm."):])
    else:
        found = _lookup(pkg, name)
    return _rendered(found) if found is not None else None


def _parents(obj):
    o = obj.parent
    while o is not None:
        yield o
        o = o.parent


def _names(obj: griffe.Object) -> set[str]:
    names = set(obj.members) if hasattr(obj, "members") else set()
    params = getattr(obj, "parameters", None)
    if params is not None:
        names |= {p.name for p in params}
    return names


def rewrite(obj: griffe.Object, text: str) -> str:
    def role(m):
        name = m.group(1).strip()
        shown = name.rsplit(".", 1)[-1] if m.group(0).count("~") else name
        target = _resolve(obj, name.rstrip("()"))
        return f"[`{shown}`][{target}]" if target else f"`{shown}`"

    text = _ROLE.sub(role, text)
    names = _names(obj)
    out, in_list = [], False
    for line in text.split("\n"):
        m = _ITEM.match(line)
        if m and m.group(1).split(", ")[0] in names:
            if not in_list and out and out[-1].strip():
                out.append("")
            items = ", ".join(f"`{n}`" for n in m.group(1).split(", "))
            out.append(f"- {items}: {line[m.end():]}")
            in_list = True
            continue
        if in_list and line.strip():          # the item goes on (Markdown joins the lines)
            out.append("    " + line.lstrip())
            continue
        in_list = False                       # a blank line ends the list
        out.append(line)
    text = "\n".join(out)
    text = re.sub(r" ::$", ":", text, flags=re.M)
    return re.sub(r"(\S)::$", r"\1:", text, flags=re.M)


class RstToMarkdown(griffe.Extension):
    """Rewrite every docstring of the loaded package (see the module docstring)."""

    def on_package(self, *, pkg: griffe.Module, **kwargs) -> None:
        todo = [pkg]
        while todo:
            obj = todo.pop()
            if obj.docstring is not None:
                obj.docstring.value = rewrite(obj, obj.docstring.value)
            todo.extend(m for m in obj.members.values() if not m.is_alias)
