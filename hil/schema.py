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


MAX_DEPTH = 32  # nesting levels of a YAML file (the deepest shipped file has 7)
MAX_NODES = 100_000  # nodes of a file with every alias expanded (the largest shipped file has about 600)
# the largest magnitude a number of a config or scenario may have where its key states no range of its own: no
# quantity of this project (N m, rad/s, kg m^2, A, s, W) comes near it, and 1e308 or a 309-digit integer is
# refused here instead of overflowing a computation later
MAGNITUDE = 1e9


class _Loader(yaml.SafeLoader):
    """yaml.SafeLoader (no object tags) reading floats as YAML 1.2 does: PyYAML's YAML 1.1 rules take
    `1e-4` (no dot) for a string, which a user writing an inertia would never expect.

    Bounded: at most MAX_DEPTH nesting levels and MAX_NODES nodes with the aliases expanded (an alias
    bomb: nine levels of seven aliases each are 40 million nodes), no alias inside the node it names (a
    recursive structure), no key twice in one mapping (PyYAML keeps the last silently)."""

    def compose_document(self):
        self._depth = 0
        self._nodes = 0
        self._open: list[str] = []  # anchors whose node is being composed
        self._sizes: dict[str, int] = {}  # anchor -> its node's size with aliases expanded
        return super().compose_document()

    def compose_node(self, parent, index):
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            if event.anchor in self._open:
                raise yaml.composer.ComposerError(None, None, f"alias *{event.anchor} inside the node it names "
                                                              "(a recursive structure)", event.start_mark)
            self._count(self._sizes.get(event.anchor, 1), event)
            return super().compose_node(parent, index)
        self._depth += 1
        if self._depth > MAX_DEPTH:
            raise yaml.composer.ComposerError(None, None, f"nested deeper than {MAX_DEPTH} levels", event.start_mark)
        anchor = getattr(event, "anchor", None)
        before = self._nodes
        self._count(1, event)
        if anchor is not None:
            self._open.append(anchor)
        try:
            node = super().compose_node(parent, index)
        finally:
            if anchor is not None:
                self._open.remove(anchor)
            self._depth -= 1
        if anchor is not None:
            self._sizes[anchor] = self._nodes - before
        return node

    def _count(self, n: int, event) -> None:
        self._nodes += n
        if self._nodes > MAX_NODES:
            raise yaml.composer.ComposerError(None, None, f"more than {MAX_NODES} values with its aliases expanded",
                                              event.start_mark)

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, Any] = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                except TypeError:  # an unhashable key: PyYAML's own error follows
                    continue
                if first is not None:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"key {key!r} given twice (first on line {first.line + 1}): each key once",
                        key_node.start_mark)
                seen[key] = key_node.start_mark
        return super().construct_mapping(node, deep=deep)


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
    except RecursionError:  # a structure the bounds above did not catch
        raise ConfigError([f"{path}: not a {what}: nested too deeply"]) from None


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
        if isinstance(value, float) and not math.isfinite(value):
            self.problems.add(key, value, "must be finite")
            return fallback
        # a key without a range of its own on a side is bounded there by MAGNITUDE (compared exactly: a
        # 309-digit integer does not overflow here)
        if (hi is None and value > MAGNITUDE) or (lo is None and not (positive or nonneg) and value < -MAGNITUDE):
            self.problems.add(key, value, f"must be within +-{MAGNITUDE:g} (no quantity of this project comes near it)")
            return fallback
        if integer and not (isinstance(value, int) or float(value).is_integer()):
            self.problems.add(key, value, "must be an integer")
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

    @staticmethod
    def finite(v: Any) -> bool:
        """A number (not a bool) that is finite and within +-MAGNITUDE (a huge integer too, exactly)."""
        return (isinstance(v, (int, float)) and not isinstance(v, bool) and -MAGNITUDE <= v <= MAGNITUDE
                and (not isinstance(v, float) or math.isfinite(v)))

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
                and all(self.finite(v) for v in row)
            )
            if not ok:
                self.problems.add(f"{key}[{k}]", row, f"must be a pair [x, y] of finite numbers within +-{MAGNITUDE:g}")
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
