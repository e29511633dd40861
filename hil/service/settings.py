"""The `service:` section of a config: the fixed-rate controller service."""

from __future__ import annotations

from dataclasses import dataclass

from hil.schema import Section


@dataclass(frozen=True)
class ServiceConfig:
    rate_hz: float = 1000.0  # control cycle rate


def load_service(sec: Section) -> ServiceConfig:
    cfg = ServiceConfig(rate_hz=sec.number("rate_hz", 1000.0, positive=True, hi=20000.0))
    sec.finish()
    return cfg
