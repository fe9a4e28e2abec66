"""TOML loading and validation helpers shared by profiles, scenarios and missions.

Each helper reads one key from a table and raises :class:`~tvpomdp_hil.errors.ConfigError`
naming the file, the dotted key and the offending value, so a user never sees a traceback for
a typo in a TOML file.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .errors import ConfigError

_MISSING = object()


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; a missing file or a syntax error becomes a ConfigError naming the file."""
    p = Path(path)
    try:
        text = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError("file not found", source=str(p)) from None
    except OSError as e:
        raise ConfigError(f"cannot read file ({e.strerror})", source=str(p)) from None
    try:
        return tomllib.loads(text.decode("utf-8"))
    except UnicodeDecodeError:
        raise ConfigError("not UTF-8 text", source=str(p)) from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"invalid TOML: {e}", source=str(p)) from None


class Table:
    """A view of one TOML table that knows its file and dotted path, for precise errors."""

    def __init__(self, data: Mapping[str, Any], source: str, path: str = "") -> None:
        if not isinstance(data, Mapping):
            raise ConfigError(f"expected a table, got {data!r}", source=source, key=path or None)
        self.data = data
        self.source = source
        self.path = path

    def _key(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def error(self, key: str, message: str) -> ConfigError:
        return ConfigError(message, source=self.source, key=self._key(key))

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = _MISSING) -> Any:
        if key not in self.data:
            if default is _MISSING:
                raise self.error(key, "required key is missing")
            return default
        return self.data[key]

    def table(self, key: str, default: Any = _MISSING) -> Table:
        v = self.raw(key, default)
        return Table(v, self.source, self._key(key))

    def tables(self, key: str, default: Any = _MISSING) -> list[Table]:
        v = self.raw(key, default)
        if not isinstance(v, Sequence) or isinstance(v, str | bytes):
            raise self.error(key, f"expected an array of tables, got {v!r}")
        return [Table(item, self.source, f"{self._key(key)}[{i}]") for i, item in enumerate(v)]

    def number(
        self,
        key: str,
        default: Any = _MISSING,
        *,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
    ) -> float:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.error(key, f"expected a number, got {v!r}")
        x = float(v)
        if not math.isfinite(x):
            raise self.error(key, f"must be finite, got {v!r}")
        if lo is not None and (x < lo or (lo_open and x == lo)):
            raise self.error(key, f"must be {'>' if lo_open else '>='} {lo}, got {v!r}")
        if hi is not None and x > hi:
            raise self.error(key, f"must be <= {hi}, got {v!r}")
        return x

    def integer(self, key: str, default: Any = _MISSING, *, lo: int | None = None, hi: int | None = None) -> int:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(key, f"expected an integer, got {v!r}")
        if lo is not None and v < lo:
            raise self.error(key, f"must be >= {lo}, got {v!r}")
        if hi is not None and v > hi:
            raise self.error(key, f"must be <= {hi}, got {v!r}")
        return int(v)

    def string(self, key: str, default: Any = _MISSING, *, choices: Sequence[str] | None = None) -> str:
        v = self.raw(key, default)
        if not isinstance(v, str):
            raise self.error(key, f"expected a string, got {v!r}")
        if choices is not None and v not in choices:
            raise self.error(key, f"must be one of {', '.join(choices)}; got {v!r}")
        return v

    def boolean(self, key: str, default: Any = _MISSING) -> bool:
        v = self.raw(key, default)
        if not isinstance(v, bool):
            raise self.error(key, f"expected true or false, got {v!r}")
        return v

    def numbers(self, key: str, default: Any = _MISSING, *, length: int | None = None) -> list[float]:
        v = self.raw(key, default)
        if not isinstance(v, Sequence) or isinstance(v, str | bytes):
            raise self.error(key, f"expected an array of numbers, got {v!r}")
        out: list[float] = []
        for i, item in enumerate(v):
            if isinstance(item, bool) or not isinstance(item, int | float) or not math.isfinite(float(item)):
                raise self.error(f"{key}[{i}]", f"expected a finite number, got {item!r}")
            out.append(float(item))
        if length is not None and len(out) != length:
            raise self.error(key, f"expected {length} numbers, got {len(out)}")
        return out

    def reject_unknown(self, allowed: Sequence[str]) -> None:
        """Raise on keys the schema does not know, so a typo is not silently ignored."""
        for k in self.data:
            if k not in allowed:
                raise self.error(k, f"unknown key (allowed: {', '.join(sorted(allowed))})")
