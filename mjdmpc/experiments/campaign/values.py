"""Checks of a campaign's raw field values (flags' strings or a campaign file's TOML values).

Each check takes ``fail``, which makes the error that names the field, from a message that
names the value.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from controllers.parameters import MPCParameters


def as_list(value: Any) -> list[Any]:
    """A field's values: a list as it is (a lone wind vector as one value), else [value]."""
    if isinstance(value, (list, tuple)) and not is_vector(value):
        return list(value)
    return [value]


def is_vector(value: Any) -> bool:
    return (
        isinstance(value, (list, tuple))
        and len(value) == 3
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    )


def string(value: Any, fail) -> str:
    if not isinstance(value, str) or not value:
        raise fail(f"expected a non-empty string, got {value!r}")
    return value.strip()


def number(value: Any, positive: bool, fail) -> float:
    if isinstance(value, bool):
        raise fail(f"expected a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise fail(f"expected a number, got {value!r}") from None
    if not math.isfinite(x) or (x <= 0 if positive else x < 0):
        raise fail(f"expected a finite number {'> 0' if positive else '>= 0'}, got {value!r}")
    return x


def optional_number(value: Any, positive: bool, fail) -> float | None:
    return None if value == "none" else number(value, positive, fail)


def one_number(values: list[Any], fail) -> float:
    if len(values) != 1:
        raise fail(f"expected one value, got {values!r}")
    return number(values[0], True, fail)


def one_int(values: list[Any], fail, minimum: int) -> int:
    if len(values) != 1 or isinstance(values[0], bool):
        raise fail(f"expected one integer, got {values!r}")
    try:
        k = int(values[0])
    except (TypeError, ValueError):
        raise fail(f"expected an integer, got {values[0]!r}") from None
    if k < minimum or str(k) != str(values[0]).strip():
        raise fail(f"expected an integer >= {minimum}, got {values[0]!r}")
    return k


def wind(value: Any, fail) -> tuple[float, float, float] | None:
    if value == "none":
        return None
    parts = value.split(",") if isinstance(value, str) else value
    if not isinstance(parts, (list, tuple)) or len(parts) != 3:
        raise fail(f"expected three numbers 'x,y,z' or 'none', got {value!r}")
    out = []
    for p in parts:
        try:
            x = float(p)
        except (TypeError, ValueError):
            raise fail(f"expected three numbers 'x,y,z' or 'none', got {value!r}") from None
        if not math.isfinite(x):
            raise fail(f"expected three finite numbers, got {value!r}")
        out.append(x)
    return tuple(out)  # type: ignore[return-value]


def max_n(values: list[Any], fail, allowed: list[str]) -> tuple[tuple[str, int], ...]:
    """From a table ``{who = N}`` or flags ``WHO=N``."""
    items: list[tuple[Any, Any]] = []
    for v in values:
        if isinstance(v, dict):
            items += list(v.items())
        elif isinstance(v, str) and "=" in v:
            items.append(tuple(v.split("=", 1)))  # type: ignore[arg-type]
        else:
            raise fail(f"expected CONTROLLER=N or PLANT=N, got {v!r}")
    out = []
    for who, limit in items:
        if who not in allowed:
            raise fail(
                f"unknown controller or plant {who!r} (expected one of {', '.join(allowed)})"
            )
        out.append((who, one_int([limit], fail, minimum=1)))
    return tuple(out)


def mpc_sweep(values: list[Any], fail) -> tuple[tuple[str, tuple[Any, ...]], ...]:
    known = {f.name for f in dataclasses.fields(MPCParameters)}
    out = []
    for table in values:
        if not isinstance(table, dict):
            raise fail(f"expected a table of MPC parameters, got {table!r}")
        for key, v in table.items():
            if key not in known:
                raise fail(f"unknown MPC parameter {key!r} (expected some of {sorted(known)})")
            out.append((key, tuple(v) if isinstance(v, list) else (v,)))
    return tuple(out)
