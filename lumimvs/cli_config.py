"""Command-line options generated from a configuration dataclass, and named presets of its values.

One option per field: named after the field (``steps_joint`` -> ``--steps-joint``), typed by its
annotation, with the field's attribute docstring (the string right after it) as the help and the
dataclass default shown. The option's own default is ``None``, "not given", so an option only
overrides: the configuration it is applied to (the dataclass default, a preset, a resumed run)
keeps every value the user did not type. A field's bounds are its own: ``cli_types.bounded``
(``dataclasses.field(metadata={"cli": {"type": ...}})``) gives the option its type, and
``check_bounds``, called by the config's own checks, refuses the same values in Python. A
command's override table only names options (older aliases, metavars, help). A field added with a
docstring gets its option without touching the command.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import sys
import textwrap
import types
import typing
from pathlib import Path
from typing import Any, Literal, NamedTuple

import click

from lumimvs.cli_types import FiniteFloat, check_number


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """``{field: docstring}`` of a class and its bases, read once from their source with ``ast``:
    every string literal right after an annotated name in the class body, whitespace-normalised.
    A class without source (made at run time) contributes nothing."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__[:-1]):  # bases first, so a subclass's text wins
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError, SyntaxError):
            continue
        body = next((n.body for n in tree.body if isinstance(n, ast.ClassDef)), [])
        for node, nxt in zip(body, body[1:]):
            if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(nxt, ast.Expr)
                    and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str)):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def first_sentence(doc: str) -> str:
    """The first sentence of a docstring: up to the first full stop outside parentheses that is
    followed by a capital (``e.g. 0.1`` and ``SamplingConfig.occlusion`` do not end it)."""
    depth = 0
    for i, ch in enumerate(doc):
        depth += {"(": 1, ")": -1}.get(ch, 0)
        if ch == "." and depth <= 0 and doc[i + 1:i + 3].strip()[:1].isupper() and doc[i + 1:i + 2] == " ":
            return doc[:i + 1]
    return doc


def help_text(doc: str, full: bool = False) -> str:
    """A field docstring as option help: its first sentence (``full``: all of it), reST's
    ````literal```` quotes dropped (a terminal shows them raw)."""
    return (doc if full else first_sentence(doc)).replace("``", "")


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    """The evaluated annotations of ``cls``; a field whose annotation cannot be evaluated (a name
    imported only for type checking) is left out, so it falls back like an unknown type."""
    try:
        return typing.get_type_hints(cls)
    except Exception:  # noqa: BLE001 - any failure of the batch: retry field by field
        ns = vars(sys.modules[cls.__module__])
        out = {}
        for f in dataclasses.fields(cls):
            try:
                out[f.name] = eval(f.type, ns) if isinstance(f.type, str) else f.type  # noqa: S307 - annotations of our own code
            except Exception:  # noqa: BLE001
                pass
        return out


def _without_none(tp):
    """``X`` of ``X | None``, ``None`` of a union of several types with ``None``, else ``tp``."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        rest = [a for a in typing.get_args(tp) if a is not type(None)]
        return rest[0] if len(rest) == 1 else None
    return tp


def check_bounds(cfg, source: str | None = None) -> None:
    """``cli_types.BoundError`` (a ``FormatError`` and a ``ValueError``) naming the field and its value
    for the first field of the dataclass ``cfg`` outside its bounds (``metadata["cli"]["type"]``, a
    range or a choice): what the field's option refuses. ``None`` passes where the annotation allows
    it; a tuple field is checked value by value. ``source``: the message's prefix (the class name)."""
    hints, owner = _hints(type(cfg)), source or type(cfg).__name__
    for f in dataclasses.fields(cfg):
        kind = f.metadata.get("cli", {}).get("type")
        if not isinstance(kind, (click.IntRange, click.FloatRange, click.Choice)):
            continue
        value, tp = getattr(cfg, f.name), hints.get(f.name)
        inner = _without_none(tp)
        if value is None and (inner is not tp or (tp is None and f.default is None)):
            continue
        tuple_field = typing.get_origin(inner) is tuple and isinstance(value, (tuple, list))
        for v in value if tuple_field else (value,):
            check_number(owner, f.name, v, kind)


def field_cli(cls: type, name: str) -> dict[str, Any]:
    """The ``metadata["cli"]`` of ``cls``'s field ``name`` (its option's type and arguments), for an
    option of another config's same-named field that takes the same values."""
    return dict(next(f for f in dataclasses.fields(cls) if f.name == name).metadata.get("cli", {}))


def same_bounds(cls: type, name: str, default: Any) -> Any:
    """A dataclass field with ``default`` and the bounds (``metadata["cli"]``) of ``cls``'s field
    ``name``: the same setting in another config, bounded once."""
    return dataclasses.field(default=default, metadata={"cli": field_cli(cls, name)})


class AnyFinite(FiniteFloat):
    """A finite float without bounds, whose help states no range (click's would read ``x<=None``)."""

    def _describe_range(self) -> str:
        return ""


def _scalar(tp) -> click.ParamType | None:
    """The click type of a scalar annotation; floats are finite (click's FLOAT takes NaN and inf)."""
    if tp is bool:
        return None
    return {int: click.INT, float: AnyFinite(), str: click.STRING, Path: click.Path(path_type=Path)}.get(tp)


def type_kwargs(tp) -> dict[str, Any] | None:
    """``click.option`` keyword arguments for an annotation, or ``None`` where it has no option:
    ``X | None`` is ``X`` (not given = keep), ``bool`` a ``--x/--no-x`` flag, ``Literal`` a choice,
    ``tuple[X, ...]`` a repeated option, ``tuple[X, Y]`` an option of two values."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        rest = [a for a in args if a is not type(None)]
        return type_kwargs(rest[0]) if len(rest) == 1 else None
    if tp is bool:
        return {"flag": True}
    if origin is Literal:
        return {"type": click.Choice([str(a) for a in args])} if all(isinstance(a, str) for a in args) else None
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            inner = _scalar(args[0])
            return {"type": inner, "multiple": True} if inner else None
        inner = [_scalar(a) for a in args]
        return {"type": click.Tuple(inner)} if inner and all(inner) else None
    t = _scalar(tp)
    return {"type": t} if t else None


def option_name(field: str) -> str:
    """``steps_joint`` -> ``--steps-joint``."""
    return "--" + field.replace("_", "-")


def _shown_default(f: dataclasses.Field) -> str | bool:
    """The dataclass default as the help shows it (``show_default`` string); none for ``None`` or a factory."""
    if f.default is dataclasses.MISSING or f.default is None:
        return False
    return str(f.default)


@dataclasses.dataclass
class Option:
    """One generated option: ``field`` of the dataclass, stored under ``dest`` in the command's arguments."""

    field: str
    dest: str
    decls: list[str]
    kwargs: dict[str, Any]

    @property
    def flag(self) -> str:
        """The option's main name, for messages (``--full-well``)."""
        return self.decls[0].split("/")[0]


class ConfigOptions:
    """The options of a dataclass's fields, usable as a decorator of a click command.

    ``exclude`` / ``only``: fields left out (runtime-only, internal, or set by other options) or the
    only ones kept. ``prefix``: prepended to the argument names, so two dataclasses with a field of
    the same name can decorate one command. ``overrides``: ``{field: {...}}`` of ``click.option``
    keyword arguments (``metavar``, ``help``, a ``type`` the annotation cannot give) plus ``aliases`` (names shown
    before the field's own, e.g. an existing short name; a flag's come after its ``--x/--no-x``, as
    pairs ``"--a/--no-a"`` or a lone negative ``" /--no-a"``) and ``name`` (the option's own name
    instead of the field's, where two dataclasses of one command share a field name); a field's
    ``metadata["cli"]`` (its bounds: ``cli_types.bounded``) is read the same way, under the
    overrides. The help is the docstring's first sentence (``full_help``: all of it), after
    ``help_prefix``. A field of a type with no option is, with
    ``unknown="skip"``, listed in ``skipped``; with ``unknown="str"`` it is taken as a string
    (listed in ``as_string``)."""

    def __init__(self, cls: type, *, prefix: str = "", exclude=(), only=None, overrides=None,
                 help_prefix: str = "", full_help: bool = False, unknown: Literal["skip", "str"] = "skip"):
        self.cls = cls
        self.skipped: list[str] = []
        self.as_string: list[str] = []
        self.options: dict[str, Option] = {}
        hints, docs, overrides = _hints(cls), field_docs(cls), overrides or {}
        for f in dataclasses.fields(cls):
            if f.name in exclude or (only is not None and f.name not in only):
                continue
            over = {**f.metadata.get("cli", {}), **overrides.get(f.name, {})}
            kw = type_kwargs(hints[f.name]) if f.name in hints else None
            if kw is None and "type" in over:
                kw = {}  # the override table gives the type the annotation does not
            if kw is None:
                if unknown == "skip":
                    self.skipped.append(f.name)
                    continue
                self.as_string.append(f.name)
                kw = {"type": click.STRING}
            self.options[f.name] = self._option(f, prefix, kw, over, help_prefix + help_text(docs.get(f.name, ""), full_help))

    @staticmethod
    def _option(f: dataclasses.Field, prefix: str, kw: dict, over: dict, help_text: str) -> Option:
        """The option of field ``f`` from its type's arguments ``kw`` and the field's overrides."""
        over = dict(over)
        name = over.pop("name", None) or option_name(f.name)
        aliases = list(over.pop("aliases", ()))
        decls = [*aliases, name]
        if kw.pop("flag", False):  # the field's own pair first: ``flag`` names it in messages
            decls = [f"{name}/--no-{name[2:]}", *aliases]
        kwargs = {"default": None, "show_default": _shown_default(f), "help": help_text, **kw, **over}
        return Option(f.name, prefix + f.name, decls, kwargs)

    def __call__(self, func):
        for opt in reversed(list(self.options.values())):
            func = click.option(*opt.decls, opt.dest, **opt.kwargs)(func)
        return func

    def take(self, params: dict[str, Any]) -> dict[str, Any]:
        """Remove this set's arguments from a command's ``params``; ``{field: value}`` of those given."""
        out = {}
        for opt in self.options.values():
            val = params.pop(opt.dest, None)
            if val is not None and val != ():
                out[opt.field] = val
        return out

    def flag(self, field: str) -> str:
        return self.options[field].flag


class Preset(NamedTuple):
    """A named set of field values (``--preset NAME``); ``doc`` is its line in the help."""

    doc: str
    values: dict[str, Any]


def preset_option(presets: dict[str, Preset], noun: str = "configuration"):
    """``--preset NAME``: start from one of ``presets`` (explicit options override its values)."""
    listing = "; ".join(f"{name}: {p.doc}" for name, p in presets.items())
    return click.option("--preset", type=click.Choice(list(presets)), default=None,
                        help=f"Start from a named {noun}; the options given override its values. {listing}.")


def with_values(d: dict[str, Any], values: dict[str, Any]) -> dict[str, Any]:
    """``d`` (a config's ``to_dict``) with ``values`` on top; a dict value (a nested config) is merged
    key by key into ``d``'s, so a preset's ``network`` overrides single fields of the run's."""
    out = dict(d)
    for key, val in values.items():
        old = out.get(key)
        out[key] = {**old, **val} if isinstance(old, dict) and isinstance(val, dict) else val
    return out


def build(cls: type, values: dict[str, Any]):
    """``cls(**values)`` from the options' values; a ``LumimvsError`` of the config's own checks
    (``__post_init__``: a rule over several fields, or one no option type states) is a usage error,
    like a value an option's type refuses."""
    from lumimvs.errors import LumimvsError

    try:
        return cls(**values)
    except LumimvsError as e:
        raise click.UsageError(str(e)) from None
