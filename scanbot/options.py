"""The command-line options of the stage configs, generated from the config dataclasses themselves.

One definition: every field of ``PlanConfig``, ``CaptureConfig`` and ``ReconConfig`` is an option of its
stage's command, of ``plan-and-scan`` and of a site in SITES.yaml (by field name), with the field's own
docstring as its help. Nothing here lists the fields again; a config class may only say how a field is
spelled on the command line (``FLAGS``), which values it takes (``CHOICES``) and how a change implies
another (its ``updated`` method).

Flag of a field: ``FLAGS[name]`` or the field name with dashes (``scan_range_m`` -> ``--scan-range-m``).
Booleans take ``--flag`` / ``--no-flag``; tuples are comma-separated (``0.7,1.55``); optional values
take ``auto`` for None. Options that the user did not give are absent from the result (argparse
``SUPPRESS``), so a preset's value stays unless the option is given.
"""

from __future__ import annotations

import argparse
import ast
import inspect
import textwrap
import typing
from dataclasses import MISSING, fields, is_dataclass
from functools import lru_cache
from typing import Any

from scanbot.errors import ConfigError


@lru_cache(maxsize=None)
def field_docs(cls) -> dict[str, str]:
    """The attribute docstrings of a dataclass (the string literal right after each field), by field."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError, SyntaxError):  # no source (a frozen build): no help text
            continue
        body = tree.body[0].body
        for a, b in zip(body, body[1:]):
            if isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name) and isinstance(b, ast.Expr) \
                    and isinstance(getattr(b, "value", None), ast.Constant) and isinstance(b.value.value, str):
                docs[a.target.id] = " ".join(b.value.value.split())
    return docs


def _kind(tp) -> tuple[str, Any, bool]:
    """(kind, element type, optional) of a field's type: kind is bool, int, float, str or tuple."""
    optional = False
    origin = typing.get_origin(tp)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        optional = len(args) < len(typing.get_args(tp))
        tp = args[0]
        origin = typing.get_origin(tp)
    if origin is tuple:
        args = [a for a in typing.get_args(tp) if a is not Ellipsis]
        return "tuple", (args[0] if args else float), optional
    return {bool: "bool", int: "int", float: "float", str: "str"}.get(tp, "str"), tp, optional


def _metavar(name: str, kind: str) -> str:
    for suffix, mv in (("_per_m2", "RATE"), ("_per_m", "RATE"), ("_m2", "M2"), ("_mps", "M/S"), ("_deg", "DEG"),
                       ("_m", "M"), ("_s", "S")):
        if name.endswith(suffix):
            return mv + ("[,...]" if kind == "tuple" else "")
    return {"int": "N", "tuple": "V[,...]"}.get(kind, "V")


def _parser_of(name: str, kind: str, elem, optional: bool, choices):
    def one(text: str, typ):
        if typ is bool:
            if text.lower() in ("1", "true", "yes", "on"):
                return True
            if text.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError(text)
        return typ(text)

    def parse(text: str):
        if optional and text.strip().lower() in ("auto", "none"):
            return None
        try:
            if kind == "tuple":
                return tuple(one(t.strip(), elem) for t in text.split(",") if t.strip())
            value = one(text.strip(), {"int": int, "float": float}.get(kind, str))
        except ValueError:
            what = {"tuple": f"comma-separated {getattr(elem, '__name__', 'value')}s", "int": "a whole number",
                    "float": "a number"}.get(kind, "a value")
            raise argparse.ArgumentTypeError(f"expected {what}" + (" or auto" if optional else "")
                                             + f", got {text!r}") from None
        if choices and value not in choices:
            raise argparse.ArgumentTypeError(f"choose from {', '.join(choices)}, got {text!r}")
        return value
    parse.__name__ = name  # argparse names the type in its messages
    return parse


def option_specs(cls) -> list[dict]:
    """One entry per field: name, flag (without dashes), kind, default, help, parser."""
    hints = typing.get_type_hints(cls)
    flags = getattr(cls, "FLAGS", {})
    choices_of = getattr(cls, "CHOICES", {})
    hidden = getattr(cls, "HIDDEN", ())
    metavars = getattr(cls, "METAVARS", {})
    docs = field_docs(cls)
    specs = []
    for f in fields(cls):
        kind, elem, optional = _kind(hints[f.name])
        default = f.default if f.default is not MISSING else None
        choices = choices_of.get(f.name)
        specs.append({"name": f.name, "flag": flags.get(f.name, f.name.replace("_", "-")), "kind": kind,
                      "default": default, "optional": optional, "choices": choices, "hidden": f.name in hidden,
                      "metavar": metavars.get(f.name) or ("{" + ",".join(choices) + "}" if choices else
                                                          _metavar(f.name, kind)),
                      "help": docs.get(f.name, ""),
                      "parse": _parser_of(f.name, kind, elem, optional, choices)})
    return specs


def _default_text(spec: dict) -> str:
    d = spec["default"]
    if d is None:
        return "auto"
    if isinstance(d, tuple):
        return ",".join(str(v) for v in d) or "none"
    return str(d)


def add_options(parser: argparse.ArgumentParser, cls, title: str, prefix: str = "", taken: set[str] | None = None,
                skip: tuple[str, ...] = (), defaults_from: str = "") -> None:
    """Add one option per field of ``cls`` to ``parser`` (in a group ``title``). ``dest`` is
    ``prefix + field``; a flag already in ``taken`` gets the stage's name in front (``--recon-max-hop``).
    ``defaults_from`` names where the defaults come from when a preset sets them."""
    group = parser.add_argument_group(title)
    taken = set() if taken is None else taken
    stage = prefix.rstrip(".")
    for spec in option_specs(cls):
        if spec["name"] in skip:
            continue
        flag = spec["flag"]
        if flag in taken or f"no-{flag}" in taken:
            flag = f"{stage}-{flag}"
        taken.add(flag)
        dest = prefix + spec["name"]
        doc = spec["help"]
        helptext = argparse.SUPPRESS if spec["hidden"] else (
            f"{doc} (default {_default_text(spec)}{defaults_from})".strip().replace("%", "%%"))
        if spec["kind"] == "bool":
            group.add_argument(f"--{flag}", dest=dest, action=argparse.BooleanOptionalAction,
                               default=argparse.SUPPRESS, help=helptext)
        else:
            group.add_argument(f"--{flag}", dest=dest, type=spec["parse"], default=argparse.SUPPRESS,
                               metavar=spec["metavar"], help=helptext)


def given(args: argparse.Namespace, cls, prefix: str = "") -> dict:
    """The fields of ``cls`` that were given on the command line: {field: value}."""
    ns = vars(args)
    return {f.name: ns[prefix + f.name] for f in fields(cls) if prefix + f.name in ns}


def coerce(cls, changes: dict, where: str) -> dict:
    """Check and convert {field: value} from a file (SITES.yaml, config.json) for ``cls``: an unknown
    field is an error naming ``where`` and the closest valid field; lists become tuples; strings are
    parsed as on the command line; numbers must be finite."""
    import difflib
    import math

    specs = {s["name"]: s for s in option_specs(cls)}
    for name in changes:
        if name not in specs:
            close = difflib.get_close_matches(str(name), list(specs), n=1)
            raise ConfigError(f"{where}: unknown setting {name!r}" + (f"; did you mean {close[0]!r}?" if close else
                                                                      f" (known: {', '.join(specs)})"))

    def number(name: str, value, integer: bool):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: {name} must be {'a whole number' if integer else 'a number'}, got {value!r}")
        if not math.isfinite(float(value) if abs(value) < 1e308 else math.inf):  # huge ints too
            raise ConfigError(f"{where}: {name} must be a finite number, got {value!r}"[:300])
        if integer and float(value) != int(value):
            raise ConfigError(f"{where}: {name} must be a whole number, got {value!r}")
        return int(value) if integer else float(value)

    hints = typing.get_type_hints(cls)
    out = {}
    for name, value in changes.items():
        s = specs[name]
        if value is None and (s["optional"] or s["default"] is None):
            out[name] = None
        elif isinstance(value, str) and s["kind"] != "str":
            try:
                out[name] = s["parse"](value)
            except argparse.ArgumentTypeError as exc:
                raise ConfigError(f"{where}: {name}: {exc}") from None
        elif s["kind"] == "tuple":
            if not isinstance(value, (list, tuple)):
                raise ConfigError(f"{where}: {name} must be a list, got {value!r}")
            elem = _kind(hints[name])[1]
            out[name] = tuple(number(name, v, elem is int) if elem in (int, float) else v for v in value)
        elif s["kind"] == "bool":
            if not isinstance(value, bool):
                raise ConfigError(f"{where}: {name} must be true or false, got {value!r}")
            out[name] = value
        elif s["kind"] in ("int", "float"):
            out[name] = number(name, value, s["kind"] == "int")
        elif not isinstance(value, str):
            raise ConfigError(f"{where}: {name} must be a string, got {value!r}")
        else:
            out[name] = value
        if s["choices"] and out[name] is not None and out[name] not in s["choices"]:
            raise ConfigError(f"{where}: {name} must be one of {', '.join(s['choices'])}, got {value!r}")
    return out


def updated(config, changes: dict):
    """``config`` with ``changes`` applied through its ``updated`` method (which knows the implied
    changes, e.g. a panorama's height from its width) or ``dataclasses.replace``."""
    if not changes:
        return config
    if hasattr(config, "updated"):
        return config.updated(changes)
    from dataclasses import replace
    return replace(config, **changes)



def config_from_dict(cls, d, where: str):
    """A config dataclass from a dict read from a file (config.json, plan.json's params, --config):
    ``coerce``'s checks, the class's ``DERIVED`` keys (written for the reader's information) skipped,
    a missing key at its default (older files lack newer fields), and the class's own range checks."""
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: expected a mapping of settings, got {type(d).__name__}")
    derived = getattr(cls, "DERIVED", frozenset())
    kw = coerce(cls, {k: v for k, v in d.items() if k not in derived}, where)
    try:
        return cls(**kw)
    except (ConfigError, TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None
