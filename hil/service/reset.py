"""The reset procedure of the controller service: a latched fault's reset, and the start's one FAULT_RESET.

The decisions are the fault policy's (``hil.service.safety``: ``present_causes``, ``reset_verification``,
``start_resets``); this room keeps the procedure's state between cycles and applies them:

* a reset request (SIGUSR1, the CLI, SupervisorRef FAULT_RESET) is a flag, acted on at the next cycle: ignored
  without a latched fault; refused (one log line) while a cause the controller sees is present; with drivers
  in FAULT a FAULT_RESET goes to them (``driver_requests``: ``verifying``) and the reset is verified within
  ``reset_timeout``; then accepted or refused;
* at the start (INIT) drivers latched in CMD_TIMEOUT (this controller was absent, the drives stayed up) get
  one FAULT_RESET, verified within ``reset_timeout``; then the normal INIT rules.

* a motor drive that restarted while the service ran (a CiA 402 drive's boot-up: ``MotorProfile.lost``) has lost
  its set-up: the reset first runs the start's set-up again (``setup``: SDO, NMT, the first feedback; blocking,
  as at the start, within the profile's start_timeout; the state is latched, torque 0, so no lost time is
  judged meanwhile), then verifies within ``reset_timeout`` that every driver reports fresh and out of FAULT;
  a set-up that fails refuses the reset (one line) and the drive stays lost.

An accepted reset clears the monitor's windows and the link's failure count, then hands over to the
service (``accepted``: its own flags, the state machine's reset, the controller's).
"""

from __future__ import annotations

import logging
from typing import Callable

from hil.errors import HilError
from hil.service import safety

log = logging.getLogger("hil.service")
SETUP_DONE = -(10 ** 12)  # the deadline's mark: a drive's set-up again just done, counted from the next cycle


def drive_setup(profile, io: Callable[[], object], mon, rx, encoder=None) -> Callable[[], str | None] | None:
    """The reset's first step for a motor drive that restarted (``profile.lost``; None without a profile): the
    start's set-up again through ``io()`` (a ProfileIO), its first feedback to the monitor; the drive.dbc frames
    that came meanwhile were dropped by the set-up (as at the start), so the receiver ``rx`` forgets their
    counters (the next frame resynchronises: the gap is this controller's, not a sender's). The step returns
    None (nothing to set up), "" (done) or why it failed. ``encoder``: an encoder drive
    (hil.protocol.encoder_drive) that restarted is set up again the same way (its first speed is not needed:
    the next SYNC brings one)."""
    if profile is None and encoder is None:
        return None

    def setup() -> str | None:
        done = None
        for drive, what in ((profile, "motor"), (encoder, "encoder")):
            if drive is None or not drive.lost:
                continue
            try:
                drive.setup_again(io())
            except HilError as exc:
                return f"the {what} drive's set-up after its restart ({exc})"
            done = ""
            rx.reset()
            if drive is profile and profile.first_feedback is not None:
                mon.take_motor(profile.first_feedback)
        return done

    return setup


class ResetProcedure:
    """The reset's state: a pending request, the verification deadline, the start's reset targets."""

    def __init__(self, sm, mon, link, lim: safety.Limits, cause: Callable[[], str],
                 accepted: Callable[[int], None], setup: Callable[[], str | None] | None = None):
        self.sm, self.mon, self.link, self.lim = sm, mon, link, lim
        self.cause = cause  # the causes the controller itself sees present ("" none)
        self.accepted = accepted  # the service's part of an accepted reset, with the cycle
        self.setup = setup  # a restarted motor drive set up again: None nothing to do, "" done, else why it failed
        self.requested: str | bool = False  # the source of a pending request
        self.deadline: int | None = None  # verifying the drivers' FAULT_RESET until this cycle
        self.start_targets: tuple[str, ...] = ()  # drivers sent FAULT_RESET at the start (safety.start_resets)
        self.start_until: int | None = None  # ... until this cycle; -1: the start's one try is spent
        self._settle = 0  # cycles to let pass after a drive's set-up again before its reset_timeout counts

    @property
    def verifying(self) -> bool:
        """A FAULT_RESET to the drivers is being verified (StateRequest carries it)."""
        return self.deadline is not None

    def request(self, source: str) -> None:
        self.requested = source or "reset requested"

    def cancel(self) -> None:
        """A new fault latched: a verification under way is void."""
        self.deadline = None

    def start_step(self, cycle: int, h, init_cycle: int) -> None:
        """The start's one FAULT_RESET to drivers latched in CMD_TIMEOUT (a controller that restarted against
        drives that stayed up), verified within reset_timeout; then the normal INIT rules."""
        if self.start_until is None:
            if h.motor_state is None or h.clutch_state is None or cycle < init_cycle + 2:
                # decided once both drivers have been heard from and have this controller's DriveCmds (a
                # driver clears CMD_TIMEOUT only with a valid DriveCmd within its timeout; the DriveCmd
                # goes out after the StateRequest in each cycle)
                return
            m, c = self.mon.mfb, self.mon.cfb
            targets = safety.start_resets(None if m is None else (m.motor_state, m.motor_fault),
                                          None if c is None else (c.clutch_state, c.clutch_fault))
            if not targets:
                self.start_until = -1
                return
            self.start_targets = targets
            self.start_until = cycle + self.lim.reset_cycles
            log.info("INIT: %s latched CMD_TIMEOUT (this controller was absent): FAULT_RESET once, verifying "
                     "within %g s", ", ".join(targets), self.lim.reset_timeout)
        elif not any(d in h.in_fault for d in self.start_targets) or cycle >= self.start_until:
            still = [d for d in self.start_targets if d in h.in_fault]
            if still:
                log.warning("INIT: %s still in FAULT after the start's FAULT_RESET", ", ".join(still))
            self.start_targets = ()
            self.start_until = -1

    def take_request(self, cycle: int, h) -> None:
        """A pending request, acted on: ignored, refused, a FAULT_RESET to verify, or accepted."""
        source, self.requested = self.requested, False
        sm = self.sm
        if sm.state not in safety.LATCHED:
            log.info("%s ignored: state %s has no latched fault", source, sm.state.name)
            return
        done = self.setup() if self.setup is not None else None
        if done:
            sm.reset(done)  # the set-up failed: refused, logged
            return
        if done == "":  # set up again: the drivers' frames since then decide (progress), from the next cycle on
            self.deadline = SETUP_DONE  # (the set-up blocked: on the wall clock the next cycle is many periods on)
            self._settle = 2
            log.info("%s: the motor drive set up again, verifying within %g s", source, self.lim.reset_timeout)
            return
        cause = self.cause()
        if cause:
            sm.reset(cause)  # refused, logged
        elif h.in_fault:
            self.deadline = cycle + self.lim.reset_cycles
            log.info("%s: FAULT_RESET to %s, verifying within %g s", source, ", ".join(h.in_fault),
                     self.lim.reset_timeout)
        else:
            self.accept(cycle)

    def progress(self, cycle: int, h) -> None:
        """Latched: the drivers' FAULT_RESET verified (or not) by its deadline."""
        if self.deadline is None:
            return
        if self.deadline == SETUP_DONE:  # the cycles right after the blocking set-up: the wall clock's late tick,
            self._settle -= 1  # then the one it skipped ahead to; the reset_timeout counts from there
            if self._settle <= 0:
                self.deadline = cycle + self.lim.reset_cycles
            return
        verdict = safety.reset_verification(h, cycle, self.link.req_cycle, self.deadline, self.lim)
        if verdict is None:
            return
        if verdict == "":
            verdict = self.cause()
        if verdict:
            self.deadline = None
            self.sm.reset(verdict)  # refused, logged
        else:
            self.accept(cycle)

    def accept(self, cycle: int) -> None:
        self.deadline = None
        self.mon.clear_after_reset()
        self.link.reset_failures()
        self.accepted(cycle)
