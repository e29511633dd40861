"""Thread safety of the compiled kernels: the predictive solver and the model's kernels called from several
threads of one process (a sweep on a thread pool, a Dask worker with 2 threads) give the serial results."""

import json
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from conftest import config_path, scenario_path
from hil.config import load_config
from hil.scenario import load_scenario


def _solve_chain(solver, w0: float, n: int, barrier=None) -> np.ndarray:
    """n warm-started real-time iterations from a speed w0 that moves every step; the results of each."""
    solver.U[0::2], solver.U[1::2] = 0.5, 1.0
    solver.P[:7] = [0.3, 0.4, 1.1, 0.5, 1.0, 0.02, 2.0]
    out = np.empty((n, solver.layout.nu + 1))
    if barrier is not None:
        barrier.wait()
    for k in range(n):
        solver.x0[:] = [w0 + 0.01 * k, w0 - 3.0, 1.0][:solver.layout.nx]
        solver.P[7:] = 25.0 + 0.02 * k
        solver.kkt[0] = np.nan
        solver.solve()
        out[k, :-1], out[k, -1] = solver.U_new, solver.kkt[0]
        solver.U[:] = solver.U_new
    return out


@pytest.mark.parametrize("mode", ["auto", "off"])
def test_predictive_solvers_in_two_threads_give_the_serial_results(mode):
    """Fact: the compiled step keeps no state between calls (daqp's workspace per call, the QP's working set
    in each solver's own buffer), the work vectors are per solver: two solvers of one structure stepping at
    the same time in two threads produce the serial trajectories bit for bit (before: one static daqp memory,
    shared)."""
    from hil.control.common import resolve_plant
    from hil.control.rti import RtiSolver
    from hil.settings.control import PredictiveConfig

    from hil.model import Params

    cfg = load_config(config_path("paper-viscous"))
    plant = resolve_plant(cfg, 1e-3, p=Params.from_config(cfg))
    pc = PredictiveConfig(horizon=20, compile=mode)
    n = 400 if mode == "auto" else 60
    serial = [_solve_chain(RtiSolver(plant, pc), w0, n) for w0 in (20.0, 35.0)]
    assert all(np.isfinite(s).all() and (s[:, -1] <= 1e-6).all() for s in serial)  # every solve succeeded
    barrier = threading.Barrier(2)
    solvers = [RtiSolver(plant, pc) for _ in range(2)]
    with ThreadPoolExecutor(2) as ex:
        futs = [ex.submit(_solve_chain, s, w0, n, barrier) for s, w0 in zip(solvers, (20.0, 35.0))]
        threaded = [f.result() for f in futs]
    for a, b in zip(serial, threaded):
        assert np.array_equal(a, b)


def test_sweep_on_two_threads_is_bit_identical_to_the_serial_sweep():
    """Fact: a robustness sweep (predictive included, the config's compile mode) on ThreadPoolExecutor(2)
    returns every metric of the serial sweep bit for bit (before the fix about 300 values of the full sweep
    differed, violation_indicator 0 -> 0.52)."""
    from hil.bench.robustness import Axis, grid, sweep

    cfg = load_config(config_path("paper-viscous"))
    scn = load_scenario(scenario_path("exp6"))
    variants = [v for v in scn.compare if v.label in ("A: baseline", "B: full")]
    axes = (Axis("flywheel_inertia", (-0.3, 0.3)), Axis("load_amplitude", (-0.5, 0.5)))
    pts = grid(axes, include_nominal=False)
    serial = sweep(cfg, scn, variants, pts, axes=axes, jobs=1, duration_scale=0.3)
    with ThreadPoolExecutor(2) as ex:
        threaded = sweep(cfg, scn, variants, pts, axes=axes, executor=ex, duration_scale=0.3)
    assert [s["compile"] for s in serial.solvers] == [cfg.control.predictive.compile]
    # json: NaN equal to NaN, floats by repr (bit for bit)
    assert json.dumps(threaded.metrics, sort_keys=True) == json.dumps(serial.metrics, sort_keys=True)
    assert serial.worst["B: full"]["violation_indicator"]["value"] == 0.0


def test_a_solver_structure_is_built_once_when_threads_ask_at_once(monkeypatch):
    """Fact: solver_function builds each structure once per process; threads asking at the same time wait
    for that build (a lock) instead of building side by side, and get the same function."""
    from hil.control import rti

    calls = []
    real = rti.build_step
    monkeypatch.setattr(rti, "build_step", lambda *a, **k: calls.append(a) or real(*a, **k))
    key = (3, 1, False, "off")  # a structure no other test uses: not in the process cache yet
    assert key not in rti._CACHE
    barrier = threading.Barrier(4)

    def ask():
        barrier.wait()
        return rti.solver_function(*key)

    with ThreadPoolExecutor(4) as ex:
        got = [f.result() for f in [ex.submit(ask) for _ in range(4)]]
    assert len(calls) == 1 and all(g[0] is got[0][0] for g in got)


def test_the_shared_codecs_decode_helper_is_per_thread(monkeypatch):
    """Fact: Codec.decode (the stateless check-and-decode of tools, on the process-wide get_codec()) keeps
    its receiver per thread: two threads decoding good frames with different counters at the same time
    each get every payload (no counter jump across threads), and one decoding a corrupted frame always gets
    its own CRC error, however the threads interleave."""
    import sys
    import time

    from hil.protocol import codec as codec_mod
    from hil.protocol.codec import get_codec
    from hil.protocol.errors import FrameError
    from hil.protocol.messages import ClutchMode, DriveCmd, MotorMode

    codec = get_codec()
    cmd = DriveCmd(MotorMode.TORQUE, ClutchMode.CURRENT, 1.5, 0.8)
    frames = [codec.encode(cmd, counter=c) for c in (3, 11, 7)]
    frames[2].data[0] ^= 0xFF  # the CRC byte
    n = 200
    barrier = threading.Barrier(3)
    reset = codec_mod.Receiver.reset
    slow = threading.local()

    def reset_and_yield(self, name=None):  # the worst interleaving: the others run between reset and check
        reset(self, name)
        if getattr(slow, "on", False):
            time.sleep(1e-4)

    monkeypatch.setattr(codec_mod.Receiver, "reset", reset_and_yield)

    def decode_all(msg):
        slow.on = msg is frames[0]
        barrier.wait()
        out = []
        for _ in range(n if slow.on else 20 * n):  # the others still decode while the slow one does
            try:
                out.append(codec.decode(msg).tau_m_cmd)
            except FrameError as exc:
                out.append(str(exc))
        return out

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # the sleeping thread takes the interpreter back at once when it wakes
    try:
        with ThreadPoolExecutor(3) as ex:
            good3, good11, bad = [f.result() for f in [ex.submit(decode_all, m) for m in frames]]
    finally:
        sys.setswitchinterval(interval)
    assert good3 == [1.5] * n and good11 == [1.5] * 20 * n
    assert len(set(bad)) == 1 and "crc" in bad[0].lower()
