"""The study protocol: a TOML file read, type-checked and validated into its records.

A protocol file has one table per section (`protocol_model`); every key is required and unknown
keys are errors, so a typo can never fall back to a silent default. Units are part of the key
names. Keys added by a later version of hsastudy (`protocol_model.LATER_KEYS`) are the one
exception: a file written before them may omit them, and they take the value that version
documents. The rules a usable protocol must meet are in `protocol_rules`; every protocol this
module returns has met them.
"""

from __future__ import annotations

import math
import tomllib
import typing
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from hsastudy.errors import ProtocolError
from hsastudy.study.protocol_model import (
    LATER_KEYS,
    LATER_SECTIONS,
    Condition,
    Protocol,
    later_default,
)
from hsastudy.study.protocol_rules import validate

__all__ = ["Condition", "Protocol", "default_protocol_path", "from_dict", "load", "loads"]

SECTIONS: dict[str, type] = {
    name: hint for name, hint in typing.get_type_hints(Protocol).items() if name != "conditions"
}


# ---- loading ------------------------------------------------------------------------------
def load(path: str | Path) -> Protocol:
    """Read, type-check and validate a protocol file. Raises ProtocolError listing every issue."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ProtocolError(str(path), ["no such file"]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ProtocolError(str(path), [f"cannot read: {exc}"]) from None
    return loads(text, source=str(path))


def loads(text: str, source: str = "<protocol>") -> Protocol:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProtocolError(source, [f"not valid TOML: {exc}"]) from None
    return from_dict(data, source)


def from_dict(data: dict, source: str = "<protocol>") -> Protocol:
    """Build a Protocol from parsed TOML (or `Protocol.to_dict()` output) and validate it."""
    issues: list[str] = []
    built: dict[str, typing.Any] = {}
    hints = typing.get_type_hints(Protocol)
    for name in data:
        if name not in hints:
            issues.append(f"unknown section [{name}] (expected one of {', '.join(hints)})")
    for name in hints:
        if name not in data and name not in LATER_SECTIONS:
            issues.append(f"missing section [{name}]")
            continue
        table = data.get(name, {})
        if not isinstance(table, dict):
            issues.append(f"[{name}] must be a table, got {table!r}")
            continue
        if name == "conditions":
            built[name] = _conditions(table, issues)
        else:
            built[name] = _section(name, SECTIONS[name], table, issues)
    if issues:
        raise ProtocolError(source, issues)
    protocol = Protocol(**built)
    issues = validate(protocol)
    if issues:
        raise ProtocolError(source, issues)
    return protocol


def _section(name: str, cls: type, table: dict, issues: list[str]):
    hints = typing.get_type_hints(cls)
    values = {}
    n_before = len(issues)
    for key in table:
        if key not in hints:
            issues.append(f"unknown key {name}.{key} (expected one of {', '.join(hints)})")
    for key, hint in hints.items():
        if key not in table:
            if (name, key) in LATER_KEYS:  # written before the key existed: its documented value
                values[key], _ = _coerce(later_default(name, key, table), hint)
                continue
            issues.append(f"missing key {name}.{key}")
            continue
        value, problem = _coerce(table[key], hint)
        if problem:
            issues.append(f"{name}.{key} = {table[key]!r}: {problem}")
        values[key] = value
    return cls(**values) if len(issues) == n_before else None


def _coerce(value, hint):
    """(value, None) if `value` has type `hint` (int accepted for float), else (None, why)."""
    if hint is bool:
        return (value, None) if isinstance(value, bool) else (None, "must be true or false")
    if hint is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
        return (value, None) if ok else (None, "must be an integer")
    if hint is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        if not ok:
            return None, "must be a number"
        if not math.isfinite(value):
            return None, "must be finite"
        return float(value), None
    if hint is str:
        return (value, None) if isinstance(value, str) else (None, "must be a string")
    origin = typing.get_origin(hint)
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list) or len(value) != len(args):
            return None, f"must be a list of {len(args)} numbers"
        out = []
        for item, arg in zip(value, args, strict=True):
            item, problem = _coerce(item, arg)
            if problem:
                return None, f"every element {problem.removeprefix('must be ')}"
            out.append(item)
        return tuple(out), None
    raise TypeError(f"unsupported protocol field type {hint!r}")  # a programming error


def _conditions(table: dict, issues: list[str]) -> tuple[Condition, ...] | None:
    out = []
    n_before = len(issues)
    for name, spec in table.items():
        if not isinstance(spec, dict):
            issues.append(f"conditions.{name} must be a table {{ command = ..., haptic = ... }}")
            continue
        cond = _section(f"conditions.{name}", _ConditionSpec, spec, issues)
        if cond is not None:
            out.append(Condition(name=name, command=cond.command, haptic=cond.haptic))
    return tuple(out) if len(issues) == n_before else None


@dataclass(frozen=True)
class _ConditionSpec:
    command: str
    haptic: bool


def default_protocol_path() -> Path:
    """`protocols/hsa2021.toml` of the working directory, else the one shipped in the package."""
    here = Path("protocols/hsa2021.toml")
    if here.exists():
        return here
    return Path(str(resources.files("hsastudy").joinpath("protocols", "hsa2021.toml")))
