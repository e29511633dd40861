"""A small validating reader for YAML mappings, shared by the config and the scenario loaders.

Every problem is recorded as one line ``key.path = value: rule`` and reading goes on, so a user sees
all problems of a file at once. Unknown keys are problems too (``Section.finish``).

Defaults are written once, as the field defaults of the section's dataclass; a reader passes them
(``sec.number("rate_hz", d.rate_hz, ...)`` with ``d = ServiceConfig()``) together with the rule. A bad
value records its problem and reads as the default (a required one as ``fallback``), so the checks that
follow still see a sensible number; the problems then stop the load.
"""

from __future__ import annotations

import math
import re
from typing import Any, Callable, Iterable

import yaml

from hil.errors import ConfigError

_MISSING = object()


class _Loader(yaml.SafeLoader):
    """yaml.SafeLoader (no object tags) reading floats as YAML 1.2 does: PyYAML's YAML 1.1 rules take
    `1e-4` (no dot) for a string, which a user writing an inertia would never expect."""


_Loader.yaml_implicit_resolvers = {k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                |[-+]?\.(?:inf|Inf|INF)
                |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."),
)


def load_yaml(path: str, what: str = "file") -> Any:
    """Load YAML safely (no object tags); a parse error becomes one ConfigError line."""
    try:
        with open(path, encoding="utf-8") as fh:
            return yaml.load(fh, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass
    except FileNotFoundError:
        raise ConfigError([f"{path}: no such {what}"]) from None
    except IsADirectoryError:
        raise ConfigError([f"{path}: is a directory, expected a YAML {what}"]) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1} column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError([f"{path}:{where}: not valid YAML ({problem})"]) from None
    except UnicodeDecodeError:
        raise ConfigError([f"{path}: not a UTF-8 text file"]) from None


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


class Problems:
    """Collects problem lines; ``raise_if_any`` turns them into one ConfigError."""

    def __init__(self, source: str = "", error: type[ConfigError] = ConfigError):
        self.source = source
        self.lines: list[str] = []
        self.error = error

    def add(self, key: str, value: Any, rule: str) -> None:
        prefix = f"{self.source}: " if self.source else ""
        shown = "" if value is _MISSING else f" = {_show(value)}"
        self.lines.append(f"{prefix}{key}{shown}: {rule}")

    def raise_if_any(self) -> None:
        if self.lines:
            raise self.error(self.lines)


class Section:
    """Typed access to one mapping; records a problem instead of raising, returns a fallback."""

    def __init__(self, data: Any, path: str, problems: Problems, absent: bool = False):
        self.path = path
        self.problems = problems
        self.used: set[str] = set()
        # absent: the section itself is missing or malformed (already reported): its keys are not
        # reported one by one as well
        self.absent = absent
        if data is None:
            data = {}
        if not isinstance(data, dict):
            problems.add(path or "(top level)", data, "must be a mapping")
            data = {}
            self.absent = True
        self.data: dict = data

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = _MISSING) -> Any:
        self.used.add(name)
        if name in self.data:
            return self.data[name]
        if default is _MISSING:
            if not self.absent:
                self.problems.add(self.key(name), _MISSING, "is required")
            return _MISSING
        return default

    def section(self, name: str, required: bool = True) -> "Section":
        self.used.add(name)
        if name not in self.data:
            if required and not self.absent:
                self.problems.add(self.key(name), _MISSING, "section is required")
            return Section({}, self.key(name), self.problems, absent=required)
        return Section(self.data[name], self.key(name), self.problems)

    def number(
        self,
        name: str,
        default: Any = _MISSING,
        *,
        positive: bool = False,
        nonneg: bool = False,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
        integer: bool = False,
        fallback: float | None = None,
    ) -> float:
        """A number within the rule; absent: ``default`` (none: required). What a bad or missing value
        reads as: ``fallback``, else the default, else 1."""
        if fallback is None:
            ok = isinstance(default, (int, float)) and not isinstance(default, bool)
            fallback = default if ok else 1.0
        value = self.raw(name, default)
        if value is _MISSING:
            return fallback
        key = self.key(name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.problems.add(key, value, "must be a number" if not integer else "must be an integer")
            return fallback
        if integer and not (isinstance(value, int) or float(value).is_integer()):
            self.problems.add(key, value, "must be an integer")
            return fallback
        if not math.isfinite(value):
            self.problems.add(key, value, "must be finite")
            return fallback
        if positive and not value > 0:
            self.problems.add(key, value, "must be > 0")
            return fallback
        if nonneg and value < 0:
            self.problems.add(key, value, "must be >= 0")
            return fallback
        if lo is not None and (value <= lo if lo_open else value < lo):
            self.problems.add(key, value, f"must be {'>' if lo_open else '>='} {lo:g}")
            return fallback
        if hi is not None and value > hi:
            self.problems.add(key, value, f"must be <= {hi:g}")
            return fallback
        return int(value) if integer else float(value)

    def choice(self, name: str, options: Iterable[str], default: Any = _MISSING) -> str:
        options = tuple(options)
        value = self.raw(name, default)
        if value is _MISSING:
            return options[0]
        if value not in options:
            self.problems.add(self.key(name), value, "must be one of " + ", ".join(options))
            return options[0]
        return value

    def string(self, name: str, default: Any = _MISSING) -> str:
        value = self.raw(name, default)
        if value is _MISSING:
            return ""
        if not isinstance(value, str):
            self.problems.add(self.key(name), value, "must be a string")
            return str(value)
        return value

    def boolean(self, name: str, default: Any = _MISSING) -> bool:
        value = self.raw(name, default)
        if value is _MISSING:
            return False
        if not isinstance(value, bool):
            self.problems.add(self.key(name), value, "must be true or false")
            return bool(value)
        return value

    def table(self, name: str, default: Any = _MISSING, min_rows: int = 2) -> tuple[tuple[float, float], ...] | None:
        """A list of [x, y] pairs of numbers with x strictly increasing."""
        value = self.raw(name, default)
        key = self.key(name)
        if value is _MISSING or value is None and default is None:
            return None
        if not isinstance(value, list) or len(value) < min_rows:
            what = "one [t, v] pair" if min_rows == 1 else "two [x, y] pairs"
            self.problems.add(key, value, f"must be a list of at least {what}")
            return None
        rows = []
        for k, row in enumerate(value):
            ok = (
                isinstance(row, (list, tuple))
                and len(row) == 2
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in row)
            )
            if not ok:
                self.problems.add(f"{key}[{k}]", row, "must be a pair [x, y] of finite numbers")
                return None
            rows.append((float(row[0]), float(row[1])))
        for k in range(1, len(rows)):
            if rows[k][0] <= rows[k - 1][0]:
                self.problems.add(f"{key}[{k}]", list(rows[k]), "x must be strictly increasing")
                return None
        return tuple(rows)

    def check(self, ok: bool, name: str, value: Any, rule: str) -> bool:
        if not ok:
            self.problems.add(self.key(name), value, rule)
        return ok

    def finish(self, allowed_extra: Callable[[str], bool] | None = None) -> None:
        """Every key not read is unknown: a problem naming it."""
        for name in self.data:
            if name not in self.used and not (allowed_extra and allowed_extra(name)):
                self.problems.add(self.key(str(name)), _MISSING, "unknown key")
