"""The daemon under its own unit: systemd/hil.service, its exposure, the compile cache of a service user
without a home, and building ahead (`hil build`)."""

from __future__ import annotations

import logging
import math
import os
import platform
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
import pytest

from conftest import ROOT, config_path, edited
from hil.config import load_config
from hil.model import Params
from rigs import notify_listener

UNIT = os.path.join(ROOT, "systemd", "hil.service")
ENV = {k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID")}
ENV["PYTHONPATH"] = ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")
# the smallest predictive solver: its cold build takes about 2 s instead of the default horizon's 15-35 s
SMALL_SOLVER = {"predictive.horizon": 4, "predictive.compile": "on"}


def unit_settings(path: str = UNIT) -> dict[str, dict[str, list[str]]]:
    """section -> key -> every value in order (systemd keys repeat: Environment=, SystemCallFilter=)."""
    out: dict[str, dict[str, list[str]]] = {}
    section = None
    with open(path, encoding="utf-8") as fh:
        for raw in fh:
            line = raw.strip()
            if not line or line.startswith(("#", ";")):
                continue
            if line.startswith("["):
                section = out.setdefault(line.strip("[]"), {})
                continue
            key, _, value = line.partition("=")
            section.setdefault(key.strip(), []).append(value.strip())
    return out


# --- the unit file ----------------------------------------------------------------------------------------
def test_systemd_unit_has_the_realtime_and_notify_settings():
    """Fact: systemd/hil.service is Type=notify with a watchdog, restarts on failure (not on a user error),
    sets SCHED_FIFO, RT priority and memlock limits, 1 ns timer slack, and its ExecStart is a valid `hil run`."""
    from hil.cli import build_parser

    svc = {k: v[-1] for k, v in unit_settings()["Service"].items()}
    assert svc["Type"] == "notify" and svc["Restart"] == "on-failure" and svc["RestartPreventExitStatus"] == "2"
    assert float(svc["WatchdogSec"].rstrip("s")) > 0
    assert svc["CPUSchedulingPolicy"] == "fifo" and int(svc["LimitRTPRIO"]) >= int(svc["CPUSchedulingPriority"])
    assert svc["LimitMEMLOCK"] == "infinity" and svc["TimerSlackNSec"] == "1"
    env = dict(v.split("=", 1) for v in unit_settings()["Service"]["Environment"])
    argv = shlex.split(svc["ExecStart"].replace("${HIL_CONFIG}", env["HIL_CONFIG"]).replace("$HIL_ARGS", env["HIL_ARGS"]))
    args = build_parser().parse_args(argv[1:])
    assert args.command == "run" and args.supervisor and args.telemetry and args.rotate_mb  # recordings rotate


def test_systemd_unit_gives_the_service_a_cache_and_keeps_realtime_without_capabilities():
    """Fact: the unit's user has no home (ProtectHome=yes), so the compile cache is the unit's own
    CacheDirectory, named by XDG_CACHE_HOME; SCHED_FIFO and mlockall come from the limits (LimitRTPRIO,
    LimitMEMLOCK) with no capability left; SocketCAN (AF_CAN), sd_notify (AF_UNIX) and the remote bridge on
    127.0.0.1 (AF_INET, IPAddressAllow=localhost) stay allowed, and the system calls for SCHED_FIFO, the CPU
    pin and mlockall (@resources, @memlock in @system-service) stay in the filter."""
    s = unit_settings()["Service"]
    svc = {k: v[-1] for k, v in s.items()}
    env = dict(v.split("=", 1) for v in s["Environment"])
    assert svc["ProtectHome"] == "yes" and svc["CacheDirectory"] == "hil"
    assert env["XDG_CACHE_HOME"] == "/var/cache/hil"
    assert svc["CapabilityBoundingSet"] == "" and svc["AmbientCapabilities"] == "" and svc["NoNewPrivileges"] == "yes"
    assert int(svc["LimitRTPRIO"]) >= int(svc["CPUSchedulingPriority"]) and svc["LimitMEMLOCK"] == "infinity"
    assert "RestrictRealtime" not in svc
    families = svc["RestrictAddressFamilies"].split()
    assert {"AF_CAN", "AF_UNIX", "AF_INET"} <= set(families)
    assert svc["IPAddressDeny"] == "any" and "localhost" in svc["IPAddressAllow"].split()
    filters = s["SystemCallFilter"]
    assert filters[0] == "@system-service" and all(f.startswith("~") for f in filters[1:])
    assert not any(g in f for f in filters[1:] for g in ("@resources", "@memlock", "@network-io"))
    assert svc["SystemCallErrorNumber"] == "EPERM"  # a refused call fails, it does not kill the loop


@pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                    reason="systemd-analyze is not installed here (Debian: apt-get install systemd)")
def test_systemd_unit_exposure_is_at_most_3_5():
    """Fact: `systemd-analyze security --offline=yes` rates the unit's exposure at 3.5 or below (it was 6.5)."""
    res = subprocess.run(["systemd-analyze", "security", "--offline=yes", "--no-pager", UNIT], capture_output=True,
                         text=True, timeout=60)
    m = re.search(r"Overall exposure level for hil.service: (\d+\.\d+)", res.stdout + res.stderr)
    assert m, res.stdout + res.stderr
    assert float(m.group(1)) <= 3.5, res.stdout


# --- the compile cache ------------------------------------------------------------------------------------
PROBE = """
import casadi as ca, os
from hil import codegen
x = ca.SX.sym("x")
for k in (2, 3):
    f = codegen.build_external(ca.Function(f"probe_{os.getpid()}_{k}", [x], [k * x]))
    print(float(f(1.5)), codegen.builds()[-1].path, codegen.builds()[-1].kept)
"""


def test_an_unwritable_cache_compiles_into_a_private_folder_with_one_warning(tmp_path):
    """Fact: with a HOME where nothing can be created (a file; ProtectHome=yes does the same to a service
    user) and XDG_CACHE_HOME unset, compiled functions still load and compute (3.0, 4.5 from 1.5): both
    go to one private temp folder, with one warning line and no traceback, and the folder is gone after exit."""
    home = tmp_path / "home"
    home.write_text("not a folder\n")
    env = {k: v for k, v in ENV.items() if k != "XDG_CACHE_HOME"}
    env.update(HOME=str(home), TMPDIR=str(tmp_path))
    res = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 0, res.stderr
    rows = [line.split() for line in res.stdout.splitlines()]
    assert [float(r[0]) for r in rows] == [3.0, 4.5] and [r[2] for r in rows] == ["False", "False"]
    private = os.path.dirname(rows[0][1])
    assert os.path.dirname(rows[1][1]) == private and private.startswith(str(tmp_path))
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "not writable (Not a directory)" in lines[0] and private in lines[0], res.stderr
    assert not os.path.exists(private)


def test_a_file_already_in_a_read_only_cache_is_used(tmp_path, monkeypatch, caplog):
    """Fact: what `hil build` put in the cache is loaded even where the cache cannot be written (a service
    reading the cache another user filled): no new build, no warning."""
    import casadi as ca

    from hil import codegen

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    x = ca.SX.sym("x")
    fun = ca.Function(f"probe_ro_{os.getpid()}", [x], [x + 1])
    first = codegen.build_external(fun)
    built = codegen.builds()[-1]
    assert built.compiled and built.kept and built.path.startswith(str(tmp_path))

    def refuse(folder):
        raise AssertionError("a cached file must not need a writable folder")

    monkeypatch.setattr(codegen, "_unwritable", refuse)
    with caplog.at_level(logging.WARNING, logger="hil.codegen"):
        again = codegen.build_external(fun)
    assert float(again(2.0)) == float(first(2.0)) == 3.0
    assert not codegen.builds()[-1].compiled and codegen.builds()[-1].path == built.path
    assert not caplog.records


def test_the_instruction_set_is_part_of_the_cache_key_and_a_refused_one_builds_the_baseline(tmp_path, monkeypatch):
    """Fact: a function built for the CPU's instruction set (hil.codegen.isa_flags) is a file of its own in the
    cache, so a CPU without that set (here: told it has none) never loads it (it would die of SIGILL) and
    builds the baseline; a compiler that refuses the flags builds the baseline; both compute the same."""
    import casadi as ca

    from hil import codegen

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    x = ca.SX.sym("x")
    fun = ca.Function(f"probe_isa_{os.getpid()}", [x], [ca.tanh(x) * 2 + x * x])
    monkeypatch.setattr(codegen, "_isa", codegen.V3_FLAGS)
    v3 = codegen.build_external(fun) if codegen.X86_64_V3 <= codegen.cpu_flags() else None
    v3_built = codegen.builds()[-1] if v3 is not None else None
    monkeypatch.setattr(codegen, "_isa", ())  # a CPU without x86-64-v3 (or HIL_ISA=portable)
    base = codegen.build_external(fun)
    base_built = codegen.builds()[-1]
    assert base_built.compiled and float(base(0.5)) == math.tanh(0.5) * 2 + 0.25
    if v3_built is not None:
        assert v3_built.compiled and v3_built.path != base_built.path and float(v3(0.5)) == float(base(0.5))
    monkeypatch.setattr(codegen, "_isa", ("-march=no-such-cpu",))  # refused by the compiler
    again = codegen.build_external(fun)
    assert not codegen.builds()[-1].compiled and codegen.builds()[-1].path == base_built.path
    assert float(again(0.5)) == float(base(0.5))


def test_the_model_built_for_x86_64_v3_gives_the_baselines_numbers_bit_for_bit(tmp_path, monkeypatch):
    """Fact: the instruction set changes the speed, not the numbers: the model's RK4 substep (friction plate:
    stick-slip, smooth signs, the table) built with -march=x86-64-v3 -ffp-contract=off returns the same
    doubles as the baseline build on 200 random states and inputs (fused multiply-adds, one rounding for
    a*b+c, would move the last bits: the flag keeps them apart)."""
    from hil import codegen
    from hil.model.integrator import NX, kernels

    if not (platform.machine() == "x86_64" and codegen.X86_64_V3 <= codegen.cpu_flags()):
        pytest.skip("not an x86-64-v3 CPU")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    cfg = load_config(config_path("friction-plate"))
    p = Params.from_config(cfg)
    sub = kernels(p, False)[0]  # CasADi's Function, in process
    built = {}
    for isa in (codegen.V3_FLAGS, ()):
        monkeypatch.setattr(codegen, "_isa", isa)
        built[isa] = codegen.build_external(sub)
    rng = np.random.default_rng(7)
    pv = np.array(p.vector())
    for _ in range(200):
        x = rng.normal(0.0, 30.0, NX)
        x[6] = rng.choice((-1.0, 0.0, 1.0))  # the clutch's mode: slipping either way or stuck
        u = np.abs(rng.normal(0.0, 2.0, 9))
        a, b = (np.array(f(x, pv, u, 2.5e-4)) for f in built.values())
        assert a.tobytes() == b.tobytes()


def test_hil_isa_portable_asks_for_the_baseline(monkeypatch):
    """Fact: HIL_ISA=portable gives no instruction-set flags (a cache to copy to other machines); any other value
    but auto is one line naming the variable and its values (a typo does not pass for auto)."""
    from hil import codegen
    from hil.errors import HilError

    monkeypatch.setattr(codegen, "_isa", None)
    monkeypatch.setenv("HIL_ISA", "portable")
    assert codegen.isa_flags() == ()
    monkeypatch.setattr(codegen, "_isa", None)
    monkeypatch.setenv("HIL_ISA", "portabel")
    with pytest.raises(HilError, match="HIL_ISA='portabel': must be auto .* or portable") as err:
        codegen.isa_flags()
    assert "\n" not in str(err.value)
    monkeypatch.delenv("HIL_ISA")
    want = codegen.V3_FLAGS if (codegen.X86_64_V3 <= codegen.cpu_flags() and platform.machine() == "x86_64") else ()
    assert codegen.isa_flags() == want


def test_nowhere_to_write_means_in_process_evaluation_or_one_line(tmp_path, monkeypatch):
    """Fact: with neither the cache nor a temp folder writable, compiling is a CompileError (never an
    OSError traceback): the model kernels evaluate in process (same numbers), and a required compile
    (control.predictive.compile: on) is one HilError line."""
    import casadi as ca

    from hil import codegen
    from hil.control.rti import compile_step
    from hil.errors import HilError
    from hil.model.integrator import compile_function

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setattr(codegen, "_unwritable", lambda folder: "Read-only file system")
    monkeypatch.setattr(codegen, "_private", None)
    x = ca.SX.sym("x")
    fun = ca.Function(f"probe_none_{os.getpid()}", [x], [3 * x])
    real_mkdtemp = tempfile.mkdtemp

    def no_private(suffix=None, prefix=None, dir=None):  # the build's work folder is made, the private one not
        if prefix == "flywheel-hil-":
            raise OSError(30, "Read-only file system")
        return real_mkdtemp(suffix, prefix, dir)

    monkeypatch.setattr(tempfile, "mkdtemp", no_private)
    with pytest.raises(codegen.CompileError, match="nowhere to write compiled code: compile cache .* temp folder"):
        codegen.build_external(fun)

    def no_temp(*a, **k):
        raise FileNotFoundError(2, "No usable temporary directory found")

    monkeypatch.setattr(tempfile, "mkdtemp", no_temp)
    with pytest.raises(codegen.CompileError, match="no writable temp folder"):
        codegen.build_external(fun)
    assert compile_function(fun) is fun and float(compile_function(fun)(2.0)) == 6.0
    with pytest.raises(HilError) as err:
        compile_step(fun, "on")
    assert "\n" not in str(err.value) and "temp folder" in str(err.value)
    assert codegen._private is None


# --- building ahead ---------------------------------------------------------------------------------------
def test_hil_build_compiles_what_hil_run_needs_and_refuses_an_unwritable_cache(tmp_path, tmp_yaml):
    """Fact: `hil build` builds the predictive solver of the config's control period (and the feedback
    estimator's steps) into the cache and says where; a second run finds it there; every other strategy has
    nothing to compile; with a cache that cannot be written it stops at once with one line (exit 2), before
    building anything."""
    cfg = tmp_yaml(edited(control=SMALL_SOLVER))
    env = {**ENV, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    cmd = [sys.executable, "-m", "hil.cli", "build", "--config", cfg]
    first = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert first.returncode == 0, first.stderr
    so = os.path.join(str(tmp_path / "cache"), "flywheel-hil")
    pred = [ln for ln in first.stdout.splitlines() if ln.startswith("predictive:")]
    assert len(pred) == 1 and "hil_rti_n4" in pred[0] and " built in " in pred[0] and so in pred[0]
    assert "baseline: nothing to compile" in first.stdout and f"compile cache: {so}" in first.stdout
    # the feedback filter's step and, with service.adaptation on (the default), the learner's (the factors in
    # its state: hil.service.learner)
    est = [ln for ln in first.stdout.splitlines() if ln.startswith("estimator:")]
    assert len(est) == 2 and all("hil_ekf_" in ln and so in ln for ln in est)
    assert sum(ln.split()[1].endswith("a") for ln in est) == 1  # one of them the adaptive step
    second = subprocess.run(cmd + ["--strategy", "predictive"], capture_output=True, text=True, env=env, timeout=120)
    assert second.returncode == 0 and "already built" in second.stdout and pred[0].split(": ")[-1] in second.stdout
    (tmp_path / "file").write_text("")
    bad = subprocess.run(cmd, capture_output=True, text=True, env={**env, "XDG_CACHE_HOME": str(tmp_path / "file")},
                         timeout=120)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "cannot be written (Not a directory)" in bad.stderr
    assert bad.stdout == ""


def test_service_comes_up_with_an_unwritable_home_and_a_cold_cache(tmp_path, tmp_yaml):
    """Fact: `hil run --strategy predictive` as a service user without a home (HOME a file, XDG_CACHE_HOME
    unset) and with a cold cache builds its solver into a private folder (one warning line, no traceback),
    tells systemd EXTEND_TIMEOUT_USEC while building and READY=1 only afterwards, then takes control of the
    virtual hardware (another process, over python-can-remote) and exits 0 at the end of its duration."""
    from hil.bench.firmware_process import start_firmware_sim

    # watchdogs far above a VM stall (this test is about the start, see test_service_wall's SIGTERM test)
    cfg = tmp_yaml(edited(control=SMALL_SOLVER, service={"watchdog": {"stale_timeout": 9.0, "lost_time": 9.0}},
                          drivers={"motor.watchdog_timeout": 10.0, "clutch.watchdog_timeout": 10.0}))
    home = tmp_path / "home"
    home.write_text("not a folder\n")
    env = {k: v for k, v in ENV.items() if k != "XDG_CACHE_HOME"}
    env.update(HOME=str(home), TMPDIR=str(tmp_path), NOTIFY_SOCKET=str(tmp_path / "notify"))
    stop_listening = notify_listener(env["NOTIFY_SOCKET"])
    sim = start_firmware_sim(cfg, "--serve-remote", "0", "--clock", "realtime", "--forever", "-q", env=ENV, cwd=ROOT)
    url = sim.url
    try:
        proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config", cfg, "--strategy", "predictive",
                               "--speed", "20", "--duration", "1.0", "--interface", "remote", "--channel", url],
                              capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    finally:
        sim.stop()
        time.sleep(0.3)
        got = stop_listening()
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    warnings = [ln for ln in proc.stderr.splitlines() if "not writable" in ln]
    assert len(warnings) == 1 and "compile cache" in warnings[0], proc.stderr
    private = re.search(r"compiling into (\S+) for this process only", warnings[0]).group(1)
    assert private.startswith(str(tmp_path)) and not os.path.exists(private)  # removed at exit
    assert re.search(r"compiled hil_rti_n4\S* in [\d.]+ s: " + re.escape(private), proc.stderr), proc.stderr
    assert "in control" in proc.stderr
    kinds = [g.split("\n")[0].split("=")[0] for g in got]
    assert "READY" in kinds, got
    ready = kinds.index("READY")
    assert "EXTEND_TIMEOUT_USEC" in kinds[:ready] and "EXTEND_TIMEOUT_USEC" not in kinds[ready:]
    extend = next(g for g in got if g.startswith("EXTEND_TIMEOUT_USEC="))
    assert int(extend.split("\n")[0].split("=")[1]) >= 10_000_000 and "STATUS=building" in extend
    assert kinds[-1] == "STOPPING"
