"""Field validators shared by every file parser (knee/1 data files, case files, study configs).

A :class:`Fields` wraps one TOML table and the place it came from (``where``: the file and
the table's path); every accessor validates one field and raises the parser's error type
with a one-line message naming the file and the field.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np

from .errors import AclplanError


def read_toml(path: Path, what: str = "file", error=AclplanError) -> dict:
    """Parse a TOML file, turning every failure into a one-line error naming the file."""
    try:
        text = Path(path).read_bytes()
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise error(f"{path}: is a folder, not a {what}") from None
    except OSError as exc:
        raise error(f"{path}: cannot read {what}: {exc.strerror}") from None
    try:
        return tomllib.loads(text.decode("utf-8-sig"))  # a byte-order mark (some editors write one) is not an error
    except UnicodeDecodeError:
        raise error(f"{path}: not a UTF-8 text file") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: malformed TOML: {exc}") from None


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


class Fields:
    """Validated access to the fields of one table."""

    def __init__(self, table, where: str, error=AclplanError, allowed=None):
        if not isinstance(table, dict):
            raise error(f"{where}: must be a table")
        self.table, self.where, self.error = table, where, error
        if allowed is not None:
            self.check_keys(allowed)

    def fail(self, message: str):
        raise self.error(f"{self.where}: {message}")

    def check_keys(self, allowed) -> None:
        unknown = sorted(set(self.table) - set(allowed))
        if unknown:
            self.fail(f"unknown field '{unknown[0]}' (allowed: {', '.join(sorted(allowed))})")

    def __contains__(self, key) -> bool:
        return key in self.table

    def _get(self, key, required):
        if key not in self.table:
            if required:
                self.fail(f"missing field '{key}'")
            return None
        return self.table[key]

    def number(self, key, default=None, required=False, positive=False, minimum=None, maximum=None,
               scale=1.0):
        v = self._get(key, required)
        if v is None:
            return None if default is None else float(default) * scale
        if not _is_number(v) or not math.isfinite(v):
            self.fail(f"field '{key}' must be a finite number")
        if positive and v <= 0:
            self.fail(f"field '{key}' must be positive (got {v:g})")
        if minimum is not None and v < minimum or maximum is not None and v > maximum:
            self.fail(f"field '{key}' must lie in [{minimum:g}, {maximum:g}] (got {v:g})")
        return float(v) * scale

    def integer(self, key, default=None, minimum=None, maximum=None):
        v = self._get(key, False)
        if v is None:
            return default
        if not isinstance(v, int) or isinstance(v, bool) or (minimum is not None and v < minimum) \
                or (maximum is not None and v > maximum):
            self.fail(f"field '{key}' must be an integer from {minimum} to {maximum}")
        return v

    def vector(self, key, n=3, default=None, required=False, scale=1.0):
        v = self._get(key, required)
        if v is None:
            return default
        if not isinstance(v, list) or len(v) != n or not all(_is_number(x) for x in v):
            self.fail(f"field '{key}' must be a list of {n} numbers")
        arr = np.array(v, dtype=float)
        if not np.all(np.isfinite(arr)):
            self.fail(f"field '{key}' has a non-finite value")
        return arr * scale

    def numbers(self, key, required=False, min_length=1):
        """A list of finite numbers (any length >= min_length)."""
        v = self._get(key, required)
        if v is None:
            return None
        if not isinstance(v, list) or len(v) < min_length or not all(_is_number(x) and math.isfinite(x) for x in v):
            self.fail(f"field '{key}' must be a list of at least {min_length} finite numbers")
        return np.array(v, dtype=float)

    def boolean(self, key, default=False):
        v = self._get(key, False)
        if v is None:
            return default
        if not isinstance(v, bool):
            self.fail(f"field '{key}' must be true or false")
        return v

    def string(self, key, default=None, required=False, choices=None):
        v = self._get(key, required)
        if v is None:
            return default
        if not isinstance(v, str) or not v:
            self.fail(f"field '{key}' must be a non-empty string")
        if choices is not None and v not in choices:
            self.fail(f"field '{key}' must be one of {', '.join(map(repr, choices))} (got {v!r})")
        return v

    def tables(self, key) -> list:
        """An array of tables ([[key]]), each wrapped as Fields."""
        v = self._get(key, False)
        if v is None:
            return []
        if not isinstance(v, list) or not all(isinstance(t, dict) for t in v):
            self.fail(f"'{key}' must be an array of tables ([[{key}]])")
        return v

    def table_of(self, key, required=False, allowed=None) -> "Fields":
        v = self._get(key, required)
        sub = f"{self.where}.{key}" if ": " in self.where else f"{self.where}: {key}"
        return Fields({} if v is None else v, sub, self.error, allowed)
