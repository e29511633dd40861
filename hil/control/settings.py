"""The `control:` section of a config: which strategy runs and its parameters (defaults documented)."""

from __future__ import annotations

from dataclasses import dataclass

from hil.schema import Section

STRATEGIES = ("baseline", "energy_shaping", "predictive")


@dataclass(frozen=True)
class ControlConfig:
    strategy: str = "energy_shaping"  # default strategy of closed-loop runs
    exchange: bool = True  # False: coupling held fixed (the paper's "energy exchange disabled")


def load_control(sec: Section) -> ControlConfig:
    exchange = sec.raw("exchange", "on")
    if exchange not in ("on", "off", True, False):
        sec.problems.add(sec.key("exchange"), exchange, "must be on or off")
    cfg = ControlConfig(
        strategy=sec.choice("strategy", STRATEGIES, "energy_shaping"),
        exchange=exchange in ("on", True),
    )
    sec.finish()
    return cfg
