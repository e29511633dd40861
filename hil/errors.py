"""The project's own error types: user errors carry a one-line message and never a traceback."""

from __future__ import annotations


class HilError(Exception):
    """Base of every error the CLI reports as one line and a non-zero exit."""


class ConfigError(HilError):
    """A configuration (or scenario) file broke one or more rules.

    ``problems`` holds one line per problem, each naming the key, the value and the rule.
    """

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("; ".join(self.problems) if self.problems else "invalid configuration")


class ScenarioError(ConfigError):
    """A scenario file broke a rule (same shape as ConfigError)."""


class WorkLimitError(HilError):
    """An input asks for more work than a run may take (substeps per period, periods, memory): the message
    says what was asked, the limit and what to change."""


class DivergedError(HilError):
    """A run went non-finite: the message names the first non-finite state and its time."""
