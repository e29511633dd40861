"""The `drivers.motor.odrive:` section: an ODrive axis as the motor drive (``drivers.motor.protocol: odrive``).

    drivers:
      motor:
        protocol: odrive
        node_id: 0                 # <axis>.config.can.node_id (0..63): frames node_id << 5 | cmd_id
        watchdog_timeout: 0.1      # s: the axis watchdog, <axis>.config.watchdog_timeout (with
                                   #   <axis>.config.enable_watchdog = True): no CAN frame to the axis for this
                                   #   long -> WATCHDOG_TIMER_EXPIRED, the axis disarms to IDLE (latched until
                                   #   Clear_Errors); every frame the service sends the axis feeds it. The
                                   #   drive's last line: docs/safety.md's nesting rule holds for it as for the
                                   #   native drive's command timeout
        odrive:
          heartbeat_rate: 0.01     # s, <axis>.config.can.heartbeat_msg_rate_ms / 1000 (ODrive's default 0.1):
                                   #   how fast the service sees the axis state and error word; a heartbeat
                                   #   older than service.watchdog.stale_timeout makes the motor's feedback stale.
                                   #   The service drives only once a heartbeat shows the axis armed (ODrive sends
                                   #   it on its timer only): at the control period (the shipped config's 0.001 at
                                   #   1 kHz) the enable completes in the cycle after the arm, as the native drive's
          torques_rate: 0.01       # s, <axis>.config.can.torques_msg_rate_ms / 1000 (0: none): Get_Torques,
                                   #   the delivered torque (Torque_Estimate) for the telemetry and estimator

Get_Encoder_Estimates must come once per control period (``<axis>.config.can.encoder_msg_rate_ms`` = 1000 /
``service.rate_hz``: 1 at 1 kHz): it is the motor's speed feedback, watched as the native MotorFb is.
The virtual axis' speed limit and current trip follow ``drivers.motor.overspeed`` and ``overcurrent``, its
speed estimate ``speed_estimator`` (ODrive's own is a PLL: ``pll``). The enable and reset handshakes are
verified within ``service.watchdog.enable_timeout`` / ``reset_timeout`` on the heartbeat's state.
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.schema import Section


@dataclass(frozen=True)
class ODriveConfig:
    heartbeat_rate: float = 0.01  # s
    torques_rate: float = 0.01  # s, 0 = not sent


def load_odrive(sec: Section, period: float | None = None, stale_timeout: float | None = None,
                defaults: ODriveConfig | None = None) -> ODriveConfig:
    """Validate a `drivers.motor.odrive:` section (problems recorded in ``sec.problems``); ``period``: the
    control period, s (the drive's cyclic messages come at whole milliseconds, at least one period apart);
    ``stale_timeout`` (service.watchdog's): the heartbeat must come more often; ``defaults``: the keys'
    defaults (drivers.encoder_drive.odrive's: no Get_Torques)."""
    d = defaults or ODriveConfig()
    cfg = ODriveConfig(
        heartbeat_rate=sec.number("heartbeat_rate", d.heartbeat_rate, positive=True, hi=10.0),
        torques_rate=sec.number("torques_rate", d.torques_rate, nonneg=True, hi=10.0),
    )
    for key in ("heartbeat_rate", "torques_rate"):
        v = getattr(cfg, key)
        if v == v and v > 0:
            ms = v * 1e3
            sec.check(abs(ms - round(ms)) < 1e-6, key, sec.data.get(key, v),
                      "the drive's message rates are whole milliseconds (<axis>.config.can.*_msg_rate_ms)")
            if period:
                sec.check(v >= period - 1e-12, key, sec.data.get(key, v),
                          f"at least one control period ({period * 1e3:g} ms)")
    hb = cfg.heartbeat_rate
    if stale_timeout and hb == hb:
        sec.check(hb < stale_timeout, "heartbeat_rate", sec.data.get("heartbeat_rate", hb),
                  f"must be shorter than service.watchdog.stale_timeout ({stale_timeout:g} s): the axis state "
                  "is watched on it")
    sec.finish()
    return cfg
