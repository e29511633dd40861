"""The bound's answer: the optimum as replayed on the integrator. Units: rad/s, N m, W, J, A, s."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

REPLAY_TOL = 1e-6  # rad/s: the replay must agree with the NLP's states at every node to this


@dataclass
class BoundResult:
    """The optimum, as replayed on the integrator (the figures below are the replay's)."""

    drive: str
    objective: str
    band: float | None  # rad/s
    torque_cap: float | None  # N m
    periodic: bool
    coil_lag: bool
    dt: float
    status: str  # IPOPT's return status
    success: bool
    iterations: int
    solve_seconds: float
    peak_tau_m: float  # N m, max |tau_m| delivered
    peak_tau_cmd: float  # N m
    max_abs_error: float  # rad/s
    rms_error: float
    energy_motor: float  # J, integral of max(P_motor, 0) (the metrics' energy_motor)
    energy_motor_net: float  # J, integral of P_motor
    energy_clutch_heat: float  # J
    peak_motor_power: float  # W, max |tau_m w_m|
    peak_motor_speed: float  # rad/s, max |w_m|
    flywheel_speed_range: tuple[float, float]  # rad/s (min, max) of w_f
    replay_error: float  # rad/s
    torque_limit: float = float("nan")  # N m: the motor torque limit the NLP and the replay took (lifted_torque)
    warm_start: str = ""  # the initial guess when not the default (hil.bound.warm: a tiled periodic optimum)
    trajectories: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    cached: bool = False

    @property
    def ok(self) -> bool:
        """IPOPT converged, the replay is a real trajectory of the integrator and, for the least peak, the
        lifted torque limit did not bind (else the answer is that limit, not the least peak)."""
        free = self.objective != "peak" or self.peak_tau_cmd < self.torque_limit - 1e-3
        return self.success and self.replay_error <= REPLAY_TOL and free

    def summary(self) -> dict:
        """The JSON-ready numbers (no trajectories)."""
        out = {k: getattr(self, k) for k in ("drive", "objective", "band", "torque_cap", "periodic", "coil_lag", "dt",
                                             "status", "success", "iterations", "solve_seconds", "peak_tau_m",
                                             "peak_tau_cmd", "max_abs_error", "rms_error", "energy_motor",
                                             "energy_motor_net", "energy_clutch_heat", "peak_motor_power",
                                             "peak_motor_speed", "replay_error", "torque_limit", "warm_start",
                                             "cached")}
        out["flywheel_speed_min"], out["flywheel_speed_max"] = self.flywheel_speed_range
        out["ok"] = self.ok
        return out
