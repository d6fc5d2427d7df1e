"""The field checks of the config's dataclasses, and the TOML writer of a resolved config.

Each check takes the dataclass instance, its table and the field's name, so that the error names
the field as a config file spells it (``train.epochs: expected an integer >= 1 ..., got true``);
a bool is not a number, a string neither a number nor a list. `uuvpid.config` uses them in the
``__post_init__`` of every table.
"""

from __future__ import annotations

import json
import math
import numbers

__all__ = ["to_toml", "toml_value"]


def _is_int(x) -> bool:
    return isinstance(x, numbers.Integral) and not isinstance(x, bool)


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


def _show(v) -> str:
    """A value as a TOML file spells it (``true``, ``"10"``, ``inf``), for messages."""
    try:
        return toml_value(v)
    except TypeError:
        return repr(v)


def _int(obj, table: str, key: str, lo: int = 1, hi: int | None = None) -> None:
    """Check that field ``key`` of ``obj`` is an integer in [lo, hi] (normalised to a Python int)."""
    v = getattr(obj, key)
    ok = _is_int(v) and v >= lo and (hi is None or v <= hi)
    want = f">= {lo}" if hi is None else f">= {lo} (at most {hi})"
    _check(ok, f"{table}.{key}: expected an integer {want}, got {_show(v)}")
    if type(v) is not int:
        object.__setattr__(obj, key, int(v))


def _num(
    obj,
    table: str,
    key: str,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> None:
    """Check that field ``key`` of ``obj`` is a finite real number in the given range."""
    v = getattr(obj, key)
    ok = isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)
    if ok and lo is not None:
        ok = v > lo if lo_open else v >= lo
    if ok and hi is not None:
        ok = v < hi if hi_open else v <= hi
    want = "a finite number"
    if lo is not None and hi is not None:
        want += f" in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    elif lo is not None:
        want += f" {'>' if lo_open else '>='} {lo:g}"
    elif hi is not None:
        want += f" {'<' if hi_open else '<='} {hi:g}"
    _check(ok, f"{table}.{key}: expected {want}, got {_show(v)}")
    if not isinstance(v, (int, float)):
        object.__setattr__(obj, key, float(v))


def _bool(obj, table: str, key: str) -> None:
    v = getattr(obj, key)
    _check(isinstance(v, bool), f"{table}.{key}: expected true or false, got {_show(v)}")


def _str(obj, table: str, key: str, choices=None, empty: bool = True) -> None:
    v = getattr(obj, key)
    if choices is not None:
        _check(
            isinstance(v, str) and v in choices,
            f"{table}.{key}: expected one of {', '.join(choices)}, got {_show(v)}",
        )
    else:
        _check(
            isinstance(v, str) and (empty or v != ""),
            f"{table}.{key}: expected a {'' if empty else 'non-empty '}string, got {_show(v)}",
        )


def _str_tuple(v, field_name: str) -> tuple:
    _check(
        isinstance(v, (list, tuple)) and all(isinstance(x, str) for x in v),
        f'{field_name}: expected a list of names (e.g. ["nominal"]), got {_show(v)}',
    )
    return tuple(v)


def _num_tuple(obj, table: str, key: str, lo: float, hi: float) -> None:
    v = getattr(obj, key)
    _check(
        isinstance(v, (list, tuple))
        and len(v) >= 1
        and all(isinstance(x, numbers.Real) and not isinstance(x, bool) and math.isfinite(x) for x in v)
        and all(lo < x <= hi for x in v),
        f"{table}.{key}: expected a non-empty list of numbers in ({lo:g}, {hi:g}], got {_show(v)}",
    )
    object.__setattr__(obj, key, tuple(float(x) for x in v))


# A minimal TOML writer for the resolved config (tomllib only reads)


def toml_value(v) -> str:
    """A value as TOML spells it (bool, number, string, list)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        if isinstance(v, float) and v != v:
            return "nan"
        if isinstance(v, float) and abs(v) == float("inf"):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v)} to TOML")


def to_toml(d: dict, prefix: str = "") -> str:
    """A nested dict as TOML text: plain keys first, then one [table] per dict."""
    lines, tables = [], []
    for k, v in d.items():
        if isinstance(v, dict):
            tables.append((k, v))
        elif v is not None:
            lines.append(f"{k} = {toml_value(v)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v in tables:
        name = f"{prefix}{k}"
        body = to_toml(v, name + ".")
        out += f"\n[{name}]\n{body}"
    return out
