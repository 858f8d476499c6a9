"""Config dataclasses as command lines: each flag takes its type, default and help from the
field it sets, so a default is written once, in the dataclass, and its docstring is the
``--help`` text.

A field's docstring is the string literal right under it in the class body (read from the
source, as documentation tools do).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import textwrap


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """{field: its docstring} of a dataclass (fields without one are left out)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):  # no source (a frozen build): flags keep their own help
        return {}
    body = tree.body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str)):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def field_default(cls: type, name: str):
    """The default of dataclass ``cls``'s field ``name``."""
    f = next((f for f in dataclasses.fields(cls) if f.name == name), None)
    if f is None:
        raise AttributeError(f"{cls.__name__} has no field {name!r}")
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    raise AttributeError(f"{cls.__name__}.{name} has no default")


def add_field(parser: argparse.ArgumentParser, flag: str, cls: type, name: str, *, help: str | None = None,
              **kwargs) -> argparse.Action:
    """``parser.add_argument(flag, ...)`` for ``cls``'s field ``name``: its default and type, and
    ``help`` (else the field's docstring) with the default appended. A boolean field that
    defaults to False is a switch (``store_true``)."""
    default = field_default(cls, name)
    text = help if help is not None else field_docs(cls).get(name, "")
    shown = kwargs.pop("shown_default", default)
    if isinstance(default, bool) and not default:
        return parser.add_argument(flag, action="store_true", default=False, help=text or None, **kwargs)
    if "type" not in kwargs and "choices" not in kwargs and isinstance(default, (int, float, str)):
        kwargs["type"] = type(default)
    text = f"{text} (default: {shown})" if text else f"default: {shown}"
    return parser.add_argument(flag, default=default, help=text.replace("%", "%%"), **kwargs)
