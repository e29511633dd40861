"""CasADi functions as compiled C: generate, compile with the system compiler, cache, load.

One place for what the model integrator and the predictive controller both do. The shared library is
cached under ``$XDG_CACHE_HOME/flywheel-hil`` (default ``~/.cache/flywheel-hil``), keyed by the generated
source, the CasADi version and the compiler flags, and written atomically so parallel processes never
load a half-written file. ``HIL_NO_COMPILE=1`` asks callers to evaluate in process instead.

Threads: a generated function that calls a function with memory of its own (the predictive step's daqp
QP) keeps that memory in static arrays, checked out per call. It is generated with CasADi's
``thread_safe`` option (a mutex around checkout/release) and compiled with ``MAX_THREADS`` memories, so
up to that many threads of one process may be inside it at once; the rest of the work memory is the
caller's (one ``Function.buffer()`` per instance). A call beyond that bound fails (the function returns
an error and writes no output; the predictive strategy counts a failed solve and falls back), it never
shares a memory. Without ``thread_safe`` two threads took the same memory: wrong QP solutions and
segfaults in a sweep on ``ThreadPoolExecutor(2)``. Building is serialised by ``BUILD_LOCK`` and the cache
file is written under a name unique to the writing thread, so builds never collide.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path
from typing import Sequence

DEFAULT_CFLAGS = ("-O3", "-fPIC", "-shared")
MAX_THREADS = 256  # memories of each nested function with memory: threads of one process inside it at once
THREAD_FLAGS = ("-pthread", f"-DCASADI_MAX_NUM_THREADS={MAX_THREADS}")
BUILD_LOCK = threading.RLock()  # one build at a time per process (the callers' caches check under it too)


class CompileError(Exception):
    """The function could not be compiled here (no compiler, or the compiler failed)."""


def cache_dir() -> Path:
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(root) / "flywheel-hil"


def compile_disabled() -> bool:
    return os.environ.get("HIL_NO_COMPILE", "") in ("1", "true", "yes")


def c_compiler() -> str | None:
    return shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")


def build_external(fun, cflags: Sequence[str] = DEFAULT_CFLAGS, extra: Sequence[str] = ()):
    """fun generated as C (thread safe, see the module docstring), compiled (or taken from the cache) and
    loaded as a CasADi external. extra: further compiler arguments after the source (include paths,
    libraries)."""
    import casadi as ca

    cc = c_compiler()
    if cc is None:
        raise CompileError("no C compiler (gcc/cc) found")
    name = fun.name()
    cflags = (*cflags, *THREAD_FLAGS)
    with BUILD_LOCK, tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": False, "thread_safe": True})
        cg.add(fun)
        source = Path(cg.generate(tmp + os.sep)).read_bytes()
        flags = " ".join((*cflags, *extra)).encode()
        key = hashlib.sha256(source + ca.__version__.encode() + flags).hexdigest()[:16]
        out = cache_dir() / f"{name}_{key}.so"
        if not out.exists():
            out.parent.mkdir(parents=True, exist_ok=True)
            c_file = Path(tmp) / f"{name}.c"
            c_file.write_bytes(source)
            so_tmp = Path(tmp) / "out.so"
            res = subprocess.run([cc, *cflags, str(c_file), *extra, "-o", str(so_tmp), "-lm"],
                                 capture_output=True, text=True, check=False)
            if res.returncode != 0:
                raise CompileError(f"compiling {name} failed: {res.stderr.strip()[:300]}")
            tmp_target = out.with_suffix(f".{os.getpid()}.{threading.get_ident()}.tmp")
            shutil.copyfile(so_tmp, tmp_target)
            os.replace(tmp_target, out)
        return ca.external(name, str(out))
