"""The `can:` section of a config: which python-can bus, and how (python-can's own terms)."""

from __future__ import annotations

from dataclasses import dataclass

from hil.schema import Section


@dataclass(frozen=True)
class CanConfig:
    interface: str = "virtual"  # any python-can interface name: virtual, remote, socketcand, socketcan, pcan, ...
    channel: str = "hil0"
    bitrate: int = 1_000_000  # bit/s
    config_context: str = ""  # a section of can.conf to take the bus from (python-can's config_context)


def load_can(sec: Section) -> CanConfig:
    cfg = CanConfig(
        interface=sec.string("interface", "virtual"),
        channel=str(sec.raw("channel", "hil0")),
        bitrate=sec.number("bitrate", 1_000_000, integer=True, positive=True, fallback=1_000_000),
        config_context=sec.string("config_context", ""),
    )
    sec.finish()
    return cfg
