"""Parameter declaration and validation: the one place every node and CLI command uses.

A :class:`ParamSet` lists :class:`Param` s (name, default, description, bounds) and the
relations between them (``d2 > d1``). ``validate`` coerces values (strings from the
command line, ints for floats), fills defaults and raises :class:`ParameterError` with one
clear line on the first problem. Nodes declare the same specs as ROS parameters with
descriptors (see ``tunnel_common.node_support``).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from tunnel_common.errors import ParameterError

Relation = Callable[[Mapping[str, Any]], str | None]


@dataclass(frozen=True)
class Param:
    """One parameter. The type is the default's: bool, int, float, str, or a list of
    floats / strings. Bounds apply to numbers and to every element of a number list."""

    name: str
    default: Any
    description: str
    unit: str = ""
    greater_than: float | None = None
    at_least: float | None = None
    less_than: float | None = None
    at_most: float | None = None
    choices: tuple[Any, ...] | None = None
    length: int | None = None  # exact length of a list parameter
    min_length: int | None = None
    strings: bool = False  # a list of strings even when the default list is empty

    @property
    def kind(self) -> str:
        d = self.default
        if isinstance(d, bool):
            return "bool"
        if isinstance(d, int):
            return "int"
        if isinstance(d, float):
            return "float"
        if isinstance(d, str):
            return "str"
        if isinstance(d, list | tuple):
            if self.strings or (d and all(isinstance(x, str) for x in d)):
                return "str_list"
            return "float_list"
        raise TypeError(f"parameter {self.name}: unsupported default {d!r}")

    def bounds_text(self) -> str:
        parts = []
        if self.greater_than is not None:
            parts.append(f"> {self.greater_than:g}")
        if self.at_least is not None:
            parts.append(f">= {self.at_least:g}")
        if self.less_than is not None:
            parts.append(f"< {self.less_than:g}")
        if self.at_most is not None:
            parts.append(f"<= {self.at_most:g}")
        if self.choices is not None:
            parts.append("one of " + ", ".join(map(str, self.choices)))
        return ", ".join(parts)

    def coerce(self, value: Any) -> Any:
        """Value converted to this parameter's type and checked against its bounds."""
        kind = self.kind
        try:
            if kind == "bool":
                v = _to_bool(value)
            elif kind == "int":
                v = _to_int(value)
            elif kind == "float":
                v = _to_float(value)
            elif kind == "str":
                if not isinstance(value, str):
                    raise ValueError("expected a string")
                v = value
            elif kind == "str_list":
                v = [str(x) for x in _to_list(value)]
            else:
                v = [_to_float(x) for x in _to_list(value)]
        except (TypeError, ValueError) as exc:
            raise ParameterError(f"parameter '{self.name}': {exc} (got {value!r})") from None
        self._check(v)
        return v

    def _check(self, v: Any) -> None:
        if isinstance(v, list):
            if self.length is not None and len(v) != self.length:
                raise ParameterError(f"parameter '{self.name}' needs {self.length} values, got {len(v)}")
            if self.min_length is not None and len(v) < self.min_length:
                raise ParameterError(
                    f"parameter '{self.name}' needs at least {self.min_length} values, got {len(v)}"
                )
            items = v if self.kind == "float_list" else []
        else:
            items = [v] if self.kind in ("int", "float") else []
        for x in items:
            if not math.isfinite(x):
                raise ParameterError(f"parameter '{self.name}' = {x} must be finite")
            bad = (
                (self.greater_than is not None and not x > self.greater_than)
                or (self.at_least is not None and not x >= self.at_least)
                or (self.less_than is not None and not x < self.less_than)
                or (self.at_most is not None and not x <= self.at_most)
            )
            if bad:
                raise ParameterError(f"parameter '{self.name}' = {x:g} must be {self.bounds_text()}")
        if self.choices is not None and v not in self.choices:
            raise ParameterError(
                f"parameter '{self.name}' = {v!r} must be one of {', '.join(map(str, self.choices))}"
            )


@dataclass(frozen=True)
class ParamSet:
    """A named group of parameters plus the relations that must hold between them."""

    name: str
    params: tuple[Param, ...]
    relations: tuple[Relation, ...] = field(default=())

    def __post_init__(self) -> None:
        names = [p.name for p in self.params]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"{self.name}: duplicate parameters {sorted(dup)}")

    def __iter__(self):
        return iter(self.params)

    def __getitem__(self, name: str) -> Param:
        for p in self.params:
            if p.name == name:
                return p
        raise KeyError(name)

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.params]

    def defaults(self) -> dict[str, Any]:
        return {p.name: (list(p.default) if isinstance(p.default, tuple | list) else p.default) for p in self}

    def merged(self, *others: ParamSet, name: str | None = None) -> ParamSet:
        """Union of this set and others (a parameter named twice keeps the first spec)."""
        params = list(self.params)
        seen = set(self.names)
        relations = list(self.relations)
        for o in others:
            params += [p for p in o.params if p.name not in seen]
            seen |= set(o.names)
            relations += list(o.relations)
        return ParamSet(name or self.name, tuple(params), tuple(relations))

    def with_defaults(self, **overrides: Any) -> ParamSet:
        """The same set with other defaults (e.g. a Table I scenario's values)."""
        unknown = set(overrides) - set(self.names)
        if unknown:
            raise KeyError(f"{self.name}: no parameters {sorted(unknown)}")
        params = tuple(
            Param(**{**p.__dict__, "default": overrides[p.name]}) if p.name in overrides else p for p in self
        )
        return ParamSet(self.name, params, self.relations)

    def validate(self, values: Mapping[str, Any] | None = None, *, allow_unknown: bool = False) -> dict[str, Any]:
        """Defaults overridden by ``values``, coerced and checked; raises ParameterError."""
        values = dict(values or {})
        unknown = sorted(set(values) - set(self.names))
        if unknown and not allow_unknown:
            raise ParameterError(
                f"unknown parameter '{unknown[0]}' for {self.name} (known: {', '.join(sorted(self.names))})"
            )
        out = {p.name: p.coerce(values[p.name]) if p.name in values else p.coerce(p.default) for p in self}
        # with allow_unknown, relations also see the caller's other values (e.g. perception's range check
        # reads section_sizing, a parameter of the core that owns the estimator)
        context = {**{k: values[k] for k in unknown}, **out}
        for relation in self.relations:
            problem = relation(context)
            if problem:
                raise ParameterError(problem)
        return out


def parse_assignments(items: Iterable[str] | None) -> dict[str, str]:
    """``["v=1.5", "beta0=0.6"]`` -> ``{"v": "1.5", "beta0": "0.6"}`` (values coerced later)."""
    out: dict[str, str] = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ParameterError(f"--param expects NAME=VALUE, got {item!r}")
        out[name] = value.strip()
    return out


def require(condition: bool, message: str) -> str | None:
    """Helper for relations: the message when the condition fails, else None."""
    return None if condition else message


def strictly_increasing(values: Sequence[float]) -> bool:
    return all(b > a for a, b in itertools.pairwise(values))


def _to_bool(value: Any) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, str) and value.strip().lower() in ("true", "1", "yes", "on"):
        return True
    if isinstance(value, str) and value.strip().lower() in ("false", "0", "no", "off"):
        return False
    raise ValueError("expected true or false")


def _to_int(value: Any) -> int:
    if isinstance(value, bool):
        raise ValueError("expected an integer")
    if isinstance(value, int):
        return value
    if isinstance(value, float) and value.is_integer():
        return int(value)
    if isinstance(value, str):
        return int(value.strip())
    raise ValueError("expected an integer")


def _to_float(value: Any) -> float:
    if isinstance(value, bool):
        raise ValueError("expected a number")
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, str):
        text = value.strip().lower()
        # Angles are often written as fractions of pi, as in Table I ("pi/4").
        try:
            return _pi_expression(text) if "pi" in text else float(text)
        except ValueError:
            raise ValueError("expected a number") from None
    raise ValueError("expected a number")


def _pi_expression(text: str) -> float:
    num, _, den = text.partition("/")
    num = num.strip()
    factor = 1.0 if num in ("pi", "") else float(num.replace("*pi", "").replace("pi", "").strip() or 1.0)
    value = factor * math.pi
    return value / float(den) if den else value


def _to_list(value: Any) -> list[Any]:
    if isinstance(value, list | tuple):
        return list(value)
    if isinstance(value, str):
        text = value.strip().strip("[]")
        return [x.strip().strip("'\"") for x in text.split(",") if x.strip()] if text else []
    raise ValueError("expected a list")
