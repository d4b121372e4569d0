"""Typed command-line options: a dataclass per subcommand, a help text per field.

Why argparse and not tyro: every user mistake must end in *one* line naming the problem
and exit status 2 (tyro prints multi-line boxes). The dataclasses stay the single source
of truth: :func:`build_parser` reads each field's type, default and ``help`` metadata.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import sys
import types
import typing
from collections.abc import Callable
from typing import Any


class UserError(Exception):
    """A mistake in the user's input: reported as one line, exit status 2."""


def opt(default: Any = None, help: str = "", *, parse: Callable[[str], Any] | None = None,
        flag: str | None = None, positional: bool = False, metavar: str | None = None,
        choices: tuple | None = None, default_factory: Callable[[], Any] | None = None,
        repeat: bool = False):
    """A dataclass field that is also a command-line option.

    ``positional=True`` with a default makes an optional positional argument;
    ``repeat=True`` lets the flag be given several times, the parsed values (tuples, e.g.
    from a comma-separated list) concatenated."""
    meta = {"help": help, "parse": parse, "flag": flag, "positional": positional,
            "metavar": metavar, "choices": choices, "repeat": repeat}
    if default_factory is not None:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


class _Concat(argparse.Action):
    """Repeated flag: concatenate the parsed tuples (a first use replaces the default)."""

    def __call__(self, parser, namespace, values, option_string=None):
        seen = getattr(namespace, f"_{self.dest}_seen", False)
        old = getattr(namespace, self.dest) if seen else ()
        setattr(namespace, self.dest, tuple(old or ()) + tuple(values))
        setattr(namespace, f"_{self.dest}_seen", True)


class _OneLineParser(argparse.ArgumentParser):
    def error(self, message):  # noqa: D401 - argparse API
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def _base_type(tp):
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return args[0] if len(args) == 1 else str
    return tp


def _converter(name: str, tp, parse):
    base = _base_type(tp)
    conv = parse or {int: int, float: float, str: str}.get(base, str)

    def convert(text: str):
        try:
            return conv(text)
        except (ValueError, TypeError) as e:
            msg = str(e) or f"invalid value {text!r}"
            raise argparse.ArgumentTypeError(msg) from None

    convert.__name__ = getattr(base, "__name__", "value")
    return convert


def add_dataclass_args(parser: argparse.ArgumentParser, cls) -> None:
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        meta = f.metadata
        tp = hints[f.name]
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        helptext = meta.get("help", "")
        if meta.get("positional"):
            optional = f.default is not dataclasses.MISSING
            parser.add_argument(f.name, type=_converter(f.name, tp, meta.get("parse")),
                                help=helptext, metavar=meta.get("metavar") or f.name.upper(),
                                nargs="?" if optional else None, default=default)
            continue
        flag = meta.get("flag") or "--" + f.name.replace("_", "-")
        if meta.get("repeat"):
            parser.add_argument(flag, dest=f.name, default=default, action=_Concat,
                                type=_converter(f.name, tp, meta.get("parse")),
                                help=helptext + " (may be repeated)", metavar=meta.get("metavar"))
            continue
        if _base_type(tp) is bool:
            parser.add_argument(flag, dest=f.name, action=argparse.BooleanOptionalAction,
                                default=default, help=helptext)
            continue
        shown = "" if default is None else f" (default: {default})"
        parser.add_argument(flag, dest=f.name, default=default, help=helptext + shown,
                            type=_converter(f.name, tp, meta.get("parse")),
                            choices=meta.get("choices"), metavar=meta.get("metavar"))


def build_parser(prog: str, description: str, commands: dict[str, tuple[type, Callable]]):
    parser = _OneLineParser(prog=prog, description=description)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_OneLineParser)
    for name, (cls, _) in commands.items():
        doc = inspect.cleandoc(cls.__doc__ or "")
        p = sub.add_parser(name, help=doc.splitlines()[0] if doc else "", description=doc,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        add_dataclass_args(p, cls)
    return parser


def parse_floats(n: int | None = None, name: str = "value"):
    """A parser for 'a,b,c' lists of finite floats (exactly ``n`` of them if given)."""

    def parse(text: str) -> tuple[float, ...]:
        parts = [t for t in text.replace(" ", "").split(",") if t != ""]
        try:
            vals = tuple(float(t) for t in parts)
        except ValueError:
            raise ValueError(f"{name} must be comma-separated numbers, got {text!r}") from None
        if n is not None and len(vals) != n:
            raise ValueError(f"{name} needs {n} comma-separated numbers, got {len(vals)}")
        if not vals:
            raise ValueError(f"{name} needs at least one number")
        if any(v != v or v in (float("inf"), float("-inf")) for v in vals):
            raise ValueError(f"{name} must be finite numbers, got {text!r}")
        return vals

    return parse


def run_cli(prog: str, description: str, commands: dict[str, tuple[type, Callable]],
            argv: list[str] | None = None) -> int:
    parser = build_parser(prog, description, commands)
    ns = parser.parse_args(argv)
    if ns.command is None:
        parser.print_help()
        return 2
    cls, fn = commands[ns.command]
    args = cls(**{f.name: getattr(ns, f.name) for f in dataclasses.fields(cls)})
    try:
        return int(fn(args) or 0)
    except UserError as e:
        sys.stderr.write(f"{prog} {ns.command}: error: {e}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(f"{prog} {ns.command}: interrupted\n")
        return 130
