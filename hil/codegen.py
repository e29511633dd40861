"""CasADi functions as compiled C: generate, compile with the system compiler, cache, load.

One place for what the model integrator and the predictive controller both do. The shared library is
cached under ``$XDG_CACHE_HOME/flywheel-hil`` (default ``~/.cache/flywheel-hil``), keyed by the generated
source, the CasADi version and the compiler flags, and written atomically so parallel processes never
load a half-written file. ``HIL_NO_COMPILE=1`` asks callers to evaluate in process instead.

A cache folder that cannot be written (a service user without a home, ProtectHome=yes, a read-only
mount) is one behaviour: a file already there is still used; a new build goes to one private temp folder
per process (removed at exit) with one warning line, so the process runs but compiles again next time;
with no writable temp folder either, ``CompileError`` (the callers evaluate in process, or refuse in one
line where compiling was required). ``hil build`` fills the cache ahead; ``builds()`` says what was built.

Instruction set: on an x86-64 CPU with the x86-64-v3 features (AVX2, FMA, BMI1/2, ...: every x86-64 server
and desktop CPU since about 2015) a function is compiled with ``-march=x86-64-v3 -ffp-contract=off``, else
for the plain x86-64 baseline (``HIL_ISA=portable`` asks for the baseline everywhere; auto is the default,
any other value a HilError). The level is part of
the cache key, so a file built for v3 and copied to a CPU without it is never loaded there (no SIGILL: that
CPU looks for the baseline file; ``HIL_ISA=portable hil build`` fills a cache to copy to other machines). A
compiler that refuses the flags (gcc before 11) builds the baseline. ``-ffp-contract=off`` keeps a*b+c two
roundings, as the baseline computes it, so both builds give the same numbers bit for bit (exp6 and the load
pulses, 5 configs x 4 strategies: every telemetry column's hash the same; tests/test_deploy.py holds the
model's substep to it); the gain is the wider instructions.

Threads: a generated function that calls a function with memory of its own (such as a CasADi QP plugin;
the predictive step calls daqp from its own C instead, hil/control/rti_ws.c, with no state between calls)
keeps that memory in static arrays, checked out per call. It is generated with CasADi's
``thread_safe`` option (a mutex around checkout/release) and compiled with ``MAX_THREADS`` memories, so
up to that many threads of one process may be inside it at once; the rest of the work memory is the
caller's (one ``Function.buffer()`` per instance). A call beyond that bound fails (the function returns
an error and writes no output; the predictive strategy counts a failed solve and falls back), it never
shares a memory. Without ``thread_safe`` two threads took the same memory: wrong QP solutions and
segfaults in a sweep on ``ThreadPoolExecutor(2)``. Building is serialised by ``BUILD_LOCK`` and the cache
file is written under a name unique to the writing thread, so builds never collide.
"""

from __future__ import annotations

import atexit
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from hil.errors import HilError

DEFAULT_CFLAGS = ("-O3", "-fPIC", "-shared")
# x86-64-v3 (the psABI level): the /proc/cpuinfo flags a CPU needs for code built with -march=x86-64-v3
# (v2's cx16 lahf_lm popcnt sse4_1 sse4_2 ssse3; v3's avx avx2 bmi1 bmi2 f16c fma abm (lzcnt) movbe xsave)
X86_64_V3 = frozenset("cx16 lahf_lm popcnt sse4_1 sse4_2 ssse3 avx avx2 bmi1 bmi2 f16c fma abm movbe xsave".split())
V3_FLAGS = ("-march=x86-64-v3", "-ffp-contract=off")
MAX_THREADS = 256  # memories of each nested function with memory: threads of one process inside it at once
THREAD_FLAGS = ("-pthread", f"-DCASADI_MAX_NUM_THREADS={MAX_THREADS}")
BUILD_LOCK = threading.RLock()  # one build at a time per process (the callers' caches check under it too)


_log = logging.getLogger("hil.codegen")


class CompileError(Exception):
    """The function could not be compiled here (no compiler, the compiler failed, nowhere to write)."""


@dataclass(frozen=True)
class Built:
    """One compiled function this process loaded: ``compiled`` False = taken from the cache; ``kept`` False =
    compiled into the private temp folder (lost at exit)."""

    name: str
    path: str
    compiled: bool
    seconds: float
    kept: bool


_BUILDS: list[Built] = []
_compiles = 0  # compiler runs started in this process (read without the lock: one int)
_private: Path | None = None  # this process's fallback folder (created under BUILD_LOCK)


def compiles() -> int:
    """How many compiler runs this process has started (one goes on while the count is ahead of ``builds()``)."""
    return _compiles


def builds() -> list[Built]:
    """Every function loaded by ``build_external`` in this process so far, in order."""
    with BUILD_LOCK:
        return list(_BUILDS)


def cache_dir() -> Path:
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(root) / "flywheel-hil"


def _is_file(path: Path) -> bool:
    try:
        return path.is_file()
    except OSError:  # e.g. EACCES on a folder of the path
        return False


def _unwritable(folder: Path) -> str | None:
    """None when folder is (made) a folder this process can write a file in, else why not."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        return exc.strerror or type(exc).__name__
    return None


def cache_problem() -> str | None:
    """None when the compile cache can be written (created if need be), else why not (one phrase)."""
    return _unwritable(cache_dir())


def build_dir() -> tuple[Path, bool]:
    """Where a new compiled file goes: (cache_dir(), True), or when that cannot be written this process's
    private temp folder and False (one warning line, the first time). CompileError when neither can be."""
    global _private
    folder = cache_dir()
    why = _unwritable(folder)
    if why is None:
        return folder, True
    with BUILD_LOCK:
        if _private is None:
            try:
                _private = Path(tempfile.mkdtemp(prefix="flywheel-hil-"))
            except OSError as exc:
                raise CompileError(f"nowhere to write compiled code: compile cache {folder} ({why}), temp folder "
                                   f"({exc.strerror or exc})") from None
            atexit.register(shutil.rmtree, str(_private), True)
            _log.warning("compile cache %s not writable (%s): compiling into %s for this process only; set "
                         "XDG_CACHE_HOME to a writable folder, or run `hil build` ahead", folder, why, _private)
        return _private, False


def compile_disabled() -> bool:
    return os.environ.get("HIL_NO_COMPILE", "") in ("1", "true", "yes")


_isa: tuple[str, ...] | None = None


def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags as Linux reports them (/proc/cpuinfo; empty where it cannot be read)."""
    try:
        with open("/proc/cpuinfo") as fh:
            return frozenset(next((line.split(":", 1)[1].split() for line in fh if line.startswith("flags")), ()))
    except OSError:
        return frozenset()


def isa_flags() -> tuple[str, ...]:
    """The instruction-set flags this CPU takes (module docstring): V3_FLAGS or () for the baseline."""
    global _isa
    if _isa is None:
        asked = os.environ.get("HIL_ISA", "") or "auto"
        if asked not in ("auto", "portable"):  # a typo must not pass for auto
            raise HilError(f"HIL_ISA={asked!r}: must be auto (the CPU's instruction set) or portable (x86-64)")
        x86 = platform.machine().lower() in ("x86_64", "amd64")
        _isa = V3_FLAGS if x86 and asked == "auto" and X86_64_V3 <= cpu_flags() else ()
    return _isa


def c_compiler() -> str | None:
    return shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")


def _target(source: bytes, name: str, cflags: Sequence[str], extra: Sequence[str]) -> tuple[Path, bool]:
    """(path, kept) of this source built with these flags: the cache's file when it is there (used even where
    the cache is read-only), else where a new build goes (build_dir)."""
    import casadi as ca

    flags = " ".join((*cflags, *extra)).encode()
    file = f"{name}_{hashlib.sha256(source + ca.__version__.encode() + flags).hexdigest()[:16]}.so"
    out = cache_dir() / file
    if _is_file(out):
        return out, True
    folder, kept = build_dir()
    return folder / file, kept


def build_external(fun, cflags: Sequence[str] = DEFAULT_CFLAGS, extra: Sequence[str] = (), *, glue: bytes = b"",
                   name: str | None = None, prelude: bytes = b""):
    """fun generated as C (thread safe, see the module docstring), compiled (or taken from the cache) and
    loaded as a CasADi external. extra: further compiler arguments after the source (include paths,
    libraries). fun may be a tuple of Functions generated into one file; glue: C source of ours appended to
    it (part of the cache key), which may define the function loaded, name (default: fun's, the first's);
    prelude: C source of ours put ahead of it (part of the key), e.g. a macro the generated code then uses."""
    global _compiles
    import casadi as ca

    cc = c_compiler()
    if cc is None:
        raise CompileError("no C compiler (gcc/cc) found")
    funs = tuple(fun) if isinstance(fun, (tuple, list)) else (fun,)
    name = name or funs[0].name()
    cflags = (*cflags, *THREAD_FLAGS)
    try:
        work = tempfile.TemporaryDirectory(prefix="flywheel-hil-build-")
    except OSError as exc:  # no usable temp folder at all
        raise CompileError(f"nowhere to generate {name}: no writable temp folder ({exc.strerror or exc})") from None
    with BUILD_LOCK, work as tmp:
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": False, "thread_safe": True})
        for f in funs:
            cg.add(f)
        source = prelude + Path(cg.generate(tmp + os.sep)).read_bytes() + glue
        isa = isa_flags()
        compiled, t0 = False, time.perf_counter()
        # the CPU's instruction set first; the baseline when the compiler refuses that (gcc < 11)
        for fl in ((*cflags, *isa), cflags) if isa else (cflags,):
            out, kept = _target(source, name, fl, extra)
            if _is_file(out):
                break
            _compiles += 1
            c_file = Path(tmp) / f"{name}.c"
            c_file.write_bytes(source)
            so_tmp = Path(tmp) / "out.so"
            res = subprocess.run([cc, *fl, str(c_file), *extra, "-o", str(so_tmp), "-lm"],
                                 capture_output=True, text=True, check=False)
            if res.returncode != 0:
                if fl != cflags:
                    continue
                raise CompileError(f"compiling {name} failed: {res.stderr.strip()[:300]}")
            tmp_target = out.with_suffix(f".{os.getpid()}.{threading.get_ident()}.tmp")
            try:
                shutil.copyfile(so_tmp, tmp_target)
                os.replace(tmp_target, out)
            except OSError as exc:  # e.g. the disk filled up: no half-written file is ever loaded
                tmp_target.unlink(missing_ok=True)
                raise CompileError(f"writing {out} failed: {exc.strerror or exc}") from None
            compiled = True
            _log.info("compiled %s in %.1f s: %s", name, time.perf_counter() - t0, out)
            break
        ext = ca.external(name, str(out))
        _BUILDS.append(Built(name, str(out), compiled, time.perf_counter() - t0, kept))
        return ext
