"""The text of `hil monitor`: one snapshot of ``hil.console.view`` as lines (``render``), with small live
plots of speed and torque (``History``, ``spark``), and the curses loop around them (``run``).

curses is the standard library's: no dependency, any terminal (an ssh session on the drive PC too); the
same ``render`` gives the `--once` text and the live screen, so what a script sees is what the operator
sees. Keys: q quits, r restarts the worst-case timing and the plots' history.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, Callable, Sequence

BLOCKS = "▁▂▃▄▅▆▇█"
PLOTTED = (("w_o", "w_ref", "rad/s"), ("tau_m", "tau_cmd", "N m"))
REAL_TIME_BAND = 0.05  # a controller within 5 % of real time is shown per wall second


def _f(v: Any, digits: int = 2, width: int = 7) -> str:
    if v is None:
        return "-".rjust(width)
    if isinstance(v, str):
        return v.rjust(width)
    return f"{v:{width}.{digits}f}"


def _ms(v: Any) -> str:
    return "-" if v is None else f"{v * 1e3:.2f} ms"


def spark(values: Sequence[float | None], lo: float, hi: float) -> str:
    """One character per value, the block's height its place in [lo, hi]; a space where there is none."""
    out = []
    span = hi - lo if hi > lo else 1.0
    for v in values:
        if v is None or not math.isfinite(v):
            out.append(" ")
            continue
        k = int((v - lo) / span * (len(BLOCKS) - 1) + 0.5)
        out.append(BLOCKS[min(len(BLOCKS) - 1, max(0, k))])
    return "".join(out)


class History:
    """The plotted values of the last ``n`` snapshots (one column each)."""

    def __init__(self, n: int = 60):
        self.n = n
        self.rows: dict[str, deque] = {k: deque(maxlen=n) for pair in PLOTTED for k in pair[:2]}

    def add(self, snap: dict) -> None:
        for k, q in self.rows.items():
            q.append(snap["values"].get(k))

    def clear(self) -> None:
        for q in self.rows.values():
            q.clear()


def render(snap: dict, history: History | None = None, source: str = "", width: int = 100) -> list[str]:
    """The monitor's screen as text lines (at most ``width`` characters each)."""
    c, d, v, bus = snap["controller"], snap["drives"], snap["values"], snap["bus"]
    lines = [f"hil monitor  {source}  (listen-only, q quits)",
             f"listening {snap['listening']:.1f} s, {snap['frames']} frames, cycle "
             f"{snap['cycle'] if snap['cycle'] is not None else '-'}", ""]
    fault = c["fault"] or "-"
    lines.append(f"controller  {c['state'] or '-':9s} fault {fault:14s} supervisor {c['supervisor_mode'] or '-':8s} "
                 f"strategy {c['strategy_status'] or '-'}")
    if c["cause"]:
        lines.append(f"  cause     {c['cause']}")
    lines.append(f"  timing    late {_ms(c['late_max'])} (worst {_ms(c['late_worst'])})   busy {_ms(c['busy_max'])} "
                 f"(worst {_ms(c['busy_worst'])})   overruns {c['overruns'] if c['overruns'] is not None else '-'}")
    rate = {None: "-", False: "ok", True: "DEGRADED"}[c.get("rate_degraded")]
    lines.append(f"            solve {_ms(c['solve_max'])} (worst {_ms(c['solve_worst'])})   rate {rate}")
    if c.get("rate_degraded"):
        lines.append("  warning   control rate degraded: the controller skips cycles (real-time options: README)")
    lines.append(f"drives      motor {d['motor_state'] or '-'} ({d['motor_fault'] or '-'}) {d['motor_mode'] or '-'}   "
                 f"clutch {d['clutch_state'] or '-'} ({d['clutch_fault'] or '-'}) {d['clutch_mode'] or '-'}   "
                 f"encoder {d['encoder_status'] or '-'}")
    md = snap.get("motor_drive")
    if md is not None:  # a motor drive of its own protocol (CiA 402, ODrive): decoded by the service's profile
        extra = f"  RESTARTED ({md['restarted']}): its set-up gone until the controller's reset" if md["restarted"] else ""
        rated = f"  rated {_f(md['rated_torque'], 3)} N m ({md['rated_source'] or 'unknown: tau_m not shown'})" \
            if "rated_torque" in md else ""
        lines.append(f"motor drive {md['protocol']} node {md['node_id']}  error 0x{md['error_code']:X}  ignored "
                     f"{sum(md['ignored'].values())}{rated}{extra}")
    ed = snap.get("encoder_drive")
    if ed is not None:  # drivers.encoder_drive: read only for its encoder, its speed the EncoderFb's w_f or w_o
        age = "never" if ed["age"] is None else f"{ed['age'] * 1e3:.1f} ms ago"
        lines.append(f"encoder drive {ed['protocol']} node {ed['node_id']} {ed['shaft']}  {ed['state'] or '-'}  error "
                     f"0x{ed['error_code']:X}  {_f(ed['w']).strip()} rad/s {age}  ignored {sum(ed['ignored'].values())}")
        if ed["fault"]:
            lines.append(f"  fault     {ed['fault']}: its speed not used")
    lines.append(f"speed       w_ref {_f(v['w_ref'])}  w_o {_f(v['w_o'])}  e {_f(v['e'])}  w_m {_f(v['w_m'])}  "
                 f"w_f {_f(v['w_f'])}  slip {_f(v['slip'])}  rad/s")
    lines.append(f"torque      tau_cmd {_f(v['tau_cmd'], 3)}  tau_m {_f(v['tau_m'], 3)}  T_hat {_f(v['T_hat'], 3)}  N m")
    lines.append(f"clutch      i_cmd {_f(v['i_cmd'], 3)}  i_clutch {_f(v['i_clutch'], 3)} A   c_cmd {_f(v['c_cmd'], 3)}  "
                 f"coupling {_f(v['coupling'], 3)}  N m s/rad")
    ad = snap.get("adaptation")
    if ad is not None:  # AdaptDiag: the filter's factors on the config's law and friction, drift in %

        def drift(k: str) -> str:
            return "-" if ad[k] is None else f"{ad[k]:+.1f} %"

        sd = "-" if ad["k_clutch_sd"] is None else f"{100 * 1.96 * ad['k_clutch_sd']:.1f} %"
        lines.append(f"adaptation  {ad['mode'] or '-':7s} clutch law {drift('drift_clutch')} (95 % +-{sd})   "
                     f"friction motor {drift('drift_friction_m')}  flywheel {drift('drift_friction_f')}   "
                     f"(from the config)")
    if history is not None:
        for key, ref, unit in PLOTTED:
            a, b = list(history.rows[key]), list(history.rows[ref])
            finite = [x for x in a + b if x is not None and math.isfinite(x)]
            lo, hi = (min(finite), max(finite)) if finite else (0.0, 1.0)
            lines.append(f"{key:7s} {spark(a, lo, hi):{history.n}s}  {lo:8.2f} .. {hi:.2f} {unit}")
            lines.append(f"{ref:7s} {spark(b, lo, hi):{history.n}s}")
    lines.append("")
    rate = bus.get("time_rate")
    scaled = rate is not None and abs(rate - 1.0) > REAL_TIME_BAND  # lockstep, faster (or slower) than real time
    per = "frames per controller second" if scaled else "frames/s over the window"
    lines.append(f"{'message':14s} {'age':>9s} {'rate':>7s} {'DBC':>6s}  {'ok':>8s} {'bad':>5s}   (rate: {per})")
    for name, m in snap["messages"].items():
        age = "never" if m["age"] is None else f"{m['age'] * 1e3:.1f} ms"
        exp = "-" if m["expected"] is None else f"{m['expected']:.0f}"
        lines.append(f"{name:14s} {age:>9s} {m['rate'] / (rate if scaled else 1.0):7.0f} {exp:>6s}  {m['ok']:8d} "
                     f"{m['bad']:5d}")
    kinds = list(snap["e2e"].items())
    lines.append("E2E         " + "  ".join(f"{k} {n}" for k, n in kinds[:4]))
    lines.append("            " + "  ".join(f"{k} {n}" for k, n in kinds[4:]))
    if scaled:
        # lockstep runs as fast as the processes go: per wall second the frames may exceed what the bus carries
        lines.append(f"bus         load {100 * bus['load_controller']:.1f} % per second of the controller's time "
                     f"(DBC worst case {100 * bus['worst_case']:.1f} %) at {bus['bitrate'] / 1000:g} kbit/s")
        lines.append(f"            the controller at {rate:.2f}x real time: {100 * bus['load']:.1f} % and "
                     f"{bus['frames_per_s']:.0f} frames/s per wall second")
    else:
        lines.append(f"bus         load {100 * bus['load']:.1f} % (DBC worst case {100 * bus['worst_case']:.1f} %), "
                     f"{bus['frames_per_s']:.0f} frames/s at {bus['bitrate'] / 1000:g} kbit/s")
    lines.append(f"            unknown ids {bus['unknown_id']}, error frames {bus['error_frames']}")
    return [ln[:width] for ln in lines]


def run(poll: Callable[[float], None], snapshot: Callable[[], dict], source: str, refresh: float,
        on_snapshot: Callable[[dict], None] | None = None, reset: Callable[[], None] | None = None) -> None:
    """The live screen: ``poll(seconds)`` takes frames for that long, then the screen is redrawn from
    ``snapshot()`` (also handed to ``on_snapshot``: --record); q quits, r resets the worst cases."""
    import curses

    def loop(scr) -> None:
        curses.curs_set(0)
        scr.nodelay(True)
        history = History()
        while True:
            poll(refresh)
            snap = snapshot()
            history.add(snap)
            if on_snapshot is not None:
                on_snapshot(snap)
            h, w = scr.getmaxyx()
            history.n = max(10, min(120, w - 42))
            for q in history.rows.values():
                if q.maxlen != history.n:
                    history.rows = {k: deque(list(x)[-history.n:], maxlen=history.n) for k, x in history.rows.items()}
                    break
            scr.erase()
            for y, line in enumerate(render(snap, history, source, w - 1)[:h - 1]):
                scr.addstr(y, 0, line)
            scr.refresh()
            key = scr.getch()
            if key in (ord("q"), ord("Q"), 27):
                return
            if key in (ord("r"), ord("R")):
                history.clear()
                if reset is not None:
                    reset()

    curses.wrapper(loop)
