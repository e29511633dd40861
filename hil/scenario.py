"""Scenarios (a bench or simulation run), per the scenario contract. Their SIGNALs (a number, steps,
table, sine, quasi_periodic, noise, sum) are hil.signals' (re-exported here).

A closed-loop scenario may list the configurations an experiment compares (the bench runs each in turn
on the same reference and load; ``hil simulate`` ignores the list)::

    compare:
      - {label: "A: baseline", strategy: baseline}
      - {label: "B: predictive, exchange off", strategy: predictive, exchange: off}
      - {label: "B: predictive", strategy: predictive}

Each entry: ``strategy`` (required, one of hil.control's), ``label`` (default: the strategy, plus
"exchange off"; unique), ``exchange`` (on | off; default: the config's control.exchange) and
``fixed_coupling`` (N m s/rad, the held coupling of baseline and of exchange: off; default: the config's).
Ablations and counterfactuals: ``preview: off`` (the predictive strategy without the reference's
preview), ``load: held`` (the same run with the load held at its value at t = 0: what the load's changes
do is the difference), ``drive: rigid`` (the rigid drive of the same total inertia: the clutch replaced
by a solid coupling, see hil.bench.runner.rigid_drive).

A scenario may inject faults (``faults:``, a list; the virtual hardware, firmware_sim, applies them; the
schema is here so that a scenario is validated whole wherever it is read). Every fault has a kind and a
time window [start, end) in simulated seconds (start default 0, end default: the end of the run). The
kinds and their own keys:

    {kind: drop,           message: M, every: 1, probability: 1.0, seed: 0}
        frames of M are lost on the bus: every n-th frame of the window, each of those with the given
        probability (seeded, reproducible). Sent frames still advance the sender's alive counter.
    {kind: delay,          message: M, delay: S}
        frames of M arrive S seconds late (rounded to whole control periods, at least one); order kept.
    {kind: corrupt_crc,    message: M, every: 1}
        the E2E CRC byte of every n-th frame of M is wrong (receivers count a crc failure).
    {kind: freeze_counter, message: M}
        the alive counter of M stays at its value at the window start (CRC valid): receivers see
        repeated counters.
    {kind: stick_encoder,  channel: w_m | w_f | w_o}
        the encoder's count stops (the speed estimate goes to 0), status stays OK: a silent failure;
        counting resumes from the frozen count after the window (an incremental encoder: counts lost).
    {kind: lose_encoder,   channel: w_m | w_f | w_o}
        the encoder signal is lost: the channel's speed is SNA; w_f/w_o: EncoderFb.encoder_status FAULT;
        w_m: the motor driver latches ENCODER.
    {kind: silence,        node: MotorDriver | ClutchDriver | Encoder | TimeMaster | EncoderDrive, restart: false}
        the node sends nothing. restart: true = the node loses power for the window (no torque / no coil
        current, ignores frames) and boots again at its end (DISABLED, counters from 0, encoder INIT).
    {kind: driver_fault,   node: MotorDriver | ClutchDriver, fault: CODE}
        the driver detects fault CODE (a name of MotorFault / ClutchFault, not NONE) while the window
        lasts: it latches it, and a reset clears it only after the window.
    {kind: open_coil}
        the clutch coil is disconnected: its current collapses to 0; the clutch driver latches OPEN_COIL
        once it has commanded current without seeing it for drivers.clutch.open_coil_time.
    {kind: clutch_drift,   factor: F, start: S, end: E}
        the plant's clutch law drifts away from the config: its table (viscous coupling c(i), MR yield
        torque T_y(i), friction-plate capacity T_cap(i)) is scaled linearly from 1 at start to F at end
        and held at F after (end required). The controller keeps the config's map: a hidden truth.
    {kind: friction_drift, factor: F, start: S, end: E}
        the same for every shaft's friction (viscous b and Coulomb T_d of motor, flywheel and output).
    Drifts of one kind multiply; F in [0.1, 3] (DRIFT_MIN, DRIFT_MAX).

M is a message the virtual hardware sends (MotorFb, EncoderFb, ClutchFb, Sync) or receives
(DriveCmd, StateRequest): on a received message the fault acts as if on the bus before the drivers.

An identification run has an ``excitation:`` section instead of a strategy: a low-bandwidth motor speed
loop with torque and clutch-current excitation, in fractions of the pair's limits (see
``hil.identify.excitation``; ``configs/scenarios/identify.yaml``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any


from hil.errors import ScenarioError
from hil.protocol.messages import ClutchFault, MotorFault
from hil.schema import _MISSING, Problems, Section, load_yaml
from hil.shipped import resolve
from hil.signals import (  # noqa: F401 (re-exported: the scenario contract's signals, read here)
    SIGNAL_KINDS, Constant, Noise, QuasiPeriodic, Signal, Sine, Steps, Sum, Table, parse_signal,
)


@dataclass(frozen=True)
class OpenLoop:
    motor_torque: Signal  # N m, the torque command
    coupling: Signal | None = None  # N m s/rad, c(t) (viscous clutch)
    clutch_current: Signal | None = None  # A, the coil current setpoint


@dataclass(frozen=True)
class Variant:
    """One configuration an experiment compares: a strategy and the control overrides it runs with."""

    label: str
    strategy: str
    exchange: bool | None = None  # None: the config's control.exchange
    fixed_coupling: float | None = None  # N m s/rad; None: the config's control.fixed_coupling
    preview: bool | None = None  # None: the config's control.predictive.preview (an ablation when off)
    load: str = ""  # "" the scenario's load; "held": held at its value at t = 0 (the counterfactual run)
    drive: str = ""  # "" this drive; "rigid": the rigid drive of the same total inertia (hil.bench.runner)

    @property
    def ablation(self) -> bool:
        """An ablation or counterfactual run (preview off, load held): analysed, not one of the compared."""
        return self.preview is False or self.load == "held"


# --- faults: ----------------------------------------------------------------------------------------
SENT_MESSAGES = ("MotorFb", "EncoderFb", "ClutchFb", "Sync")
RECEIVED_MESSAGES = ("DriveCmd", "StateRequest")
MESSAGES = SENT_MESSAGES + RECEIVED_MESSAGES
CHANNELS = ("w_m", "w_f", "w_o")
NODES = ("MotorDriver", "ClutchDriver", "Encoder", "TimeMaster", "EncoderDrive")  # EncoderDrive: drivers.encoder_drive
DRIVER_NODES = ("MotorDriver", "ClutchDriver")
MESSAGE_KINDS = ("drop", "delay", "corrupt_crc", "freeze_counter")
DRIFT_KINDS = ("clutch_drift", "friction_drift")  # the plant drifts from the config (not a failure)
KINDS = MESSAGE_KINDS + ("stick_encoder", "lose_encoder", "silence", "driver_fault", "open_coil") + DRIFT_KINDS
DRIFT_MIN, DRIFT_MAX = 0.1, 3.0  # the factor's range: a clutch or bearing that kept 10 % .. 300 % of its law
NODE_FAULTS = {"MotorDriver": MotorFault, "ClutchDriver": ClutchFault}


@dataclass(frozen=True)
class FaultInjection:
    """One entry of the scenario's `faults:` list (see the module docstring), validated."""

    kind: str
    start: float  # s
    end: float  # s (inf: to the end of the run)
    message: str = ""  # message kinds
    channel: str = ""  # encoder kinds
    node: str = ""  # silence, driver_fault
    code: int = 0  # driver_fault: the fault code (MotorFault / ClutchFault value)
    every: int = 1  # drop, corrupt_crc
    probability: float = 1.0  # drop
    seed: int = 0  # drop
    delay: float = 0.0  # delay, s
    restart: bool = False  # silence
    index: int = 0  # position in the scenario's list (for messages)
    factor: float = 1.0  # clutch_drift, friction_drift: the scale reached at end

    def active(self, t: float) -> bool:
        return self.start <= t < self.end

    def drift(self, t: float) -> float:
        """A drift's scale at time t: 1 before start, linear to ``factor`` at end, held after."""
        if t <= self.start:
            return 1.0
        if t >= self.end:
            return self.factor
        return 1.0 + (self.factor - 1.0) * (t - self.start) / (self.end - self.start)

    def describe(self) -> str:
        what = self.message or self.channel or self.node or ""
        if self.kind == "driver_fault":
            what = f"{self.node} {NODE_FAULTS[self.node](self.code).name}"
        end = "end" if math.isinf(self.end) else f"{self.end:g} s"
        if self.kind in DRIFT_KINDS:
            what = f"x{self.factor:g}"
        return f"faults[{self.index}] {self.kind} {what} [{self.start:g} s, {end})".replace("  ", " ")


def parse_faults(raw: Iterable[Any], source: str = "", problems: Problems | None = None) -> tuple[FaultInjection, ...]:
    """Validate the scenario's raw `faults:` list: ScenarioError with one line per problem, naming the key
    (into ``problems`` instead, when given: the scenario's own, raised with its other problems)."""
    own = problems is None
    problems = Problems(source, ScenarioError) if problems is None else problems
    out = []
    for k, item in enumerate(raw or ()):
        if not isinstance(item, dict):
            problems.add(f"faults[{k}]", item, "must be a mapping with a kind: " + ", ".join(KINDS))
            continue
        f = _parse_one(Section(item, f"faults[{k}]", problems), k)
        if f is not None:
            out.append(f)
    if own:
        problems.raise_if_any()
    return tuple(out)


def _parse_one(sec: Section, index: int) -> FaultInjection | None:
    kind = sec.raw("kind")
    if kind is _MISSING:
        return None  # recorded as required
    if kind not in KINDS:
        sec.problems.add(sec.key("kind"), kind, "must be one of " + ", ".join(KINDS))
        return None
    start = sec.number("start", 0.0, nonneg=True)
    end_raw = sec.raw("end", None)
    end = math.inf
    if end_raw is not None:
        end = sec.number("end", positive=True)
        sec.check(end > start, "end", end_raw, f"must be after start ({start:g} s)")
    elif kind in DRIFT_KINDS:
        sec.problems.add(sec.key("end"), None, "a drift ramps from start to end: give end (s)")
    f: dict[str, Any] = {"kind": kind, "start": start, "end": end, "index": index}
    if kind in MESSAGE_KINDS:
        f["message"] = sec.choice("message", MESSAGES)
    if kind in ("drop", "corrupt_crc"):
        f["every"] = int(sec.number("every", 1, integer=True, positive=True, fallback=1))
    if kind == "drop":
        f["probability"] = sec.number("probability", 1.0, lo=0.0, lo_open=True, hi=1.0)
        f["seed"] = int(sec.number("seed", 0, integer=True, nonneg=True, fallback=0))
    if kind == "delay":
        f["delay"] = sec.number("delay", positive=True, hi=60.0, fallback=0.001)
    if kind in ("stick_encoder", "lose_encoder"):
        f["channel"] = sec.choice("channel", CHANNELS)
    if kind == "silence":
        f["node"] = sec.choice("node", NODES)
        f["restart"] = sec.boolean("restart", False)
    if kind == "driver_fault":
        node = sec.choice("node", DRIVER_NODES)
        f["node"] = node
        codes = [m.name for m in NODE_FAULTS[node] if m.name != "NONE"]
        name = sec.choice("fault", codes)
        f["code"] = int(NODE_FAULTS[node][name])
    if kind in DRIFT_KINDS:
        f["factor"] = sec.number("factor", lo=DRIFT_MIN, hi=DRIFT_MAX)
    sec.finish()
    return FaultInjection(**f)



@dataclass(frozen=True)
class Excitation:
    """An identification run (``excitation:``; the loop that runs it: hil.identify.excitation). Every
    signal is a fraction of the pair's limits."""

    speed: Signal  # motor speed setpoint, fraction of motor.speed_max
    motor_torque: Signal  # added motor torque, fraction of motor.torque_max
    clutch_current: Signal  # coil current setpoint, fraction of clutch.current_max
    bandwidth: float = 3.0  # rad/s, the loop's bandwidth on the rigid drive
    speed_limit: float = 0.5  # fraction of motor.speed_max
    torque_limit: float = 0.95  # fraction of motor.torque_max (the loop's own share)


def _parse_excitation(sec: Section, problems: Problems) -> Excitation:
    sig = {name: parse_signal(sec.raw(name, 0.0), sec.key(name), problems)
           for name in ("speed", "motor_torque", "clutch_current")}
    exc = Excitation(
        speed=sig["speed"], motor_torque=sig["motor_torque"], clutch_current=sig["clutch_current"],
        bandwidth=sec.number("bandwidth", 3.0, positive=True, hi=50.0),
        speed_limit=sec.number("speed_limit", 0.5, positive=True, hi=0.9),
        torque_limit=sec.number("torque_limit", 0.95, positive=True, hi=1.0),
    )
    sec.finish()
    return exc


@dataclass(frozen=True)
class Scenario:
    name: str
    duration: float  # s
    reference: Signal  # w_ref(t), rad/s
    load: Signal  # T_L(t), N m
    open_loop: OpenLoop | None = None
    strategy: str | None = None  # closed loop: which strategy (None = the config's)
    initial: tuple[float, float] = (0.0, 0.0)  # (w_m, w_f) at t = 0, rad/s
    faults: tuple[FaultInjection, ...] = ()  # fault injections (the virtual hardware applies them)
    source: str = ""
    compare: tuple[Variant, ...] = ()  # the configurations an experiment compares (bench); empty: none
    excitation: Excitation | None = None  # an identification run; None: none


def parse_scenario(data: Any, source: str = "") -> Scenario:
    problems = Problems(source, ScenarioError)
    top = Section(data, "", problems)
    name = top.string("name", source or "scenario")
    duration = top.number("duration", positive=True, hi=1e6)
    reference = parse_signal(top.raw("reference", 0.0), "reference", problems)
    load = parse_signal(top.raw("load", 0.0), "load", problems)
    open_loop = None
    if top.has("open_loop"):
        ol = top.section("open_loop")
        tau = parse_signal(ol.raw("motor_torque"), ol.key("motor_torque"), problems)
        coupling = clutch_current = None
        if ol.has("coupling") and ol.has("clutch_current"):
            ol.raw("coupling"), ol.raw("clutch_current")
            problems.add(ol.key("coupling"), ol.data["coupling"], "give coupling or clutch_current, not both")
        elif ol.has("coupling"):
            coupling = parse_signal(ol.raw("coupling"), ol.key("coupling"), problems)
        elif ol.has("clutch_current"):
            clutch_current = parse_signal(ol.raw("clutch_current"), ol.key("clutch_current"), problems)
        else:
            problems.add(ol.key("coupling"), None, "open_loop needs coupling (N m s/rad) or clutch_current (A)")
        ol.finish()
        open_loop = OpenLoop(tau, coupling, clutch_current)
    strategy = top.raw("strategy", None)
    if strategy is not None:
        from hil.settings.control import STRATEGIES

        if strategy not in STRATEGIES:
            problems.add("strategy", strategy, "must be one of " + ", ".join(STRATEGIES))
    init = top.section("initial", required=False)
    initial = (init.number("w_m", 0.0), init.number("w_f", 0.0))
    init.finish()
    faults = top.raw("faults", [])
    if not isinstance(faults, list):
        problems.add("faults", faults, "must be a list of mappings")
        faults = []
    faults = parse_faults(faults, source, problems)
    compare = _parse_compare(top, problems, open_loop is not None) if top.has("compare") else ()
    excitation = None
    if top.has("excitation"):
        excitation = _parse_excitation(top.section("excitation"), problems)
        for other in ("open_loop", "compare", "strategy"):
            if top.has(other):
                problems.add(other, top.data[other], "an identification run (excitation:) runs no strategy: remove "
                                                     f"{other} or excitation")
    top.finish()
    problems.raise_if_any()
    return Scenario(name, duration, reference, load, open_loop, strategy, initial, tuple(faults), source=source,
                    compare=compare, excitation=excitation)


def _on_off(value: Any) -> bool | None:
    if value in (True, "on"):
        return True
    if value in (False, "off"):
        return False
    return None


def _parse_compare(top: Section, problems: Problems, open_loop: bool) -> tuple[Variant, ...]:
    from hil.settings.control import STRATEGIES

    body = top.raw("compare")
    if open_loop:
        problems.add("compare", body, "an open-loop scenario runs no strategy: remove compare or open_loop")
        return ()
    if not isinstance(body, list) or not body:
        problems.add("compare", body, "must be a non-empty list of {label, strategy, exchange, fixed_coupling}")
        return ()
    out: list[Variant] = []
    for k, entry in enumerate(body):
        sec = Section(entry, f"compare[{k}]", problems)
        strategy = sec.choice("strategy", STRATEGIES)
        exchange = None
        if sec.has("exchange"):
            exchange = _on_off(sec.raw("exchange"))
            if exchange is None:
                problems.add(sec.key("exchange"), sec.data["exchange"], "must be on or off")
        fixed = sec.number("fixed_coupling", nonneg=True) if sec.raw("fixed_coupling", None) is not None else None
        preview = None
        if sec.has("preview"):
            preview = _on_off(sec.raw("preview"))
            if preview is None:
                problems.add(sec.key("preview"), sec.data["preview"], "must be on or off")
        load = sec.choice("load", LOAD_MODES, "") if sec.has("load") else ""
        drive = sec.choice("drive", DRIVES, "") if sec.has("drive") else ""
        default_label = strategy + (", exchange off" if exchange is False else "")
        label = sec.string("label", default_label).strip()
        if not label:
            problems.add(sec.key("label"), label, "must not be empty")
        elif any(v.label == label for v in out):
            problems.add(sec.key("label"), label, "is already used by an earlier compare entry: labels must be unique")
        sec.finish()
        out.append(Variant(label, strategy, exchange, fixed, preview, load, drive))
    return tuple(out)


LOAD_MODES = ("held",)  # compare[].load: the counterfactual run with the load held at its t = 0 value
DRIVES = ("rigid",)  # compare[].drive: the rigid drive of the same total inertia


def load_scenario(path: str) -> Scenario:
    """Load and validate one YAML scenario file: a path, or the name of a shipped one (``hil.shipped.resolve``)."""
    path = resolve("scenario", path)
    return parse_scenario(load_yaml(path, "scenario file"), source=str(path))
