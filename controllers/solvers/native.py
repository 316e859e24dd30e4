"""C code compiled at run time with the machine's compiler, cached on disk, loaded by ctypes.

A library is named by the SHA-256 of its source, the compiler command and the compiler's
version, so a changed source or compiler builds anew and an unchanged one is loaded from the
cache in milliseconds. The cache is ``$MJDMPC_CACHE``, else ``$XDG_CACHE_HOME/mjdmpc``, else
``~/.cache/mjdmpc``. Builds are written under a temporary name and renamed into place, so no
process ever loads a half-written library; a build holds an exclusive lock (``flock``) on a
lock file beside the library, so when many processes (a campaign's workers) need the same
library at once, one builds it and the others wait for it and load the one it built.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import functools
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

import casadi as ca

log = logging.getLogger(__name__)

CC_FLAGS = ("-O3", "-fPIC", "-shared", "-std=c99", "-ffp-contract=off")
"""Flags for every build; ``$CC`` chooses the compiler (default: cc, then gcc, then clang).
``-ffp-contract=off`` keeps every product and sum as written (what ISO C mode gives GCC
already; clang would otherwise fuse them where the CPU has FMA). ``-O3`` vectorises and
unrolls more than ``-O2`` but, without ``-ffast-math``, changes no result: the agent
solver's crowded swap-1000 batches took 6-14 % less time with it, the same bits
(docs/performance.md), and a first build about 10 % longer."""
AVX2_FLAG = "-mavx2"
"""Added where the CPU has AVX2 (:func:`cpu_flags`): the compiler's vectorised loops then take
four doubles at a time. Products and sums stay as written (``CC_FLAGS``), so a library built
with it computes what the plain build computes bit for bit (tested on a flight). An
iteration of the centralized solver at 50 UAVs takes about a third less time, the agent
solver's crowded batches 2-6 % less (docs/performance.md)."""
OPENMP_FLAG = "-fopenmp"
"""Tried first; a compiler without OpenMP (Apple's clang) builds without it, serially (the
pragmas are then ignored)."""
COMPILE_TIMEOUT_S = 300.0

OMP_WAIT_POLICY = "passive"
"""OpenMP's wait policy for the compiled solvers, unless the user sets ``OMP_WAIT_POLICY``:
threads that finish a parallel region sleep instead of spinning, so a solver keeps its speed on
a machine it shares (spinning threads fight any other busy process for the cores). libgomp reads
it once, when the first compiled library loads it, which happens here."""


class CompilerError(RuntimeError):
    """No C compiler was found, or it failed on a source (its output is in the message)."""


@functools.cache
def cpu_flags() -> tuple[str, ...]:
    """The flags for this CPU: ``AVX2_FLAG`` on an x86-64 Linux whose /proc/cpuinfo lists
    avx2, unless ``$MJDMPC_NO_AVX2`` is set; elsewhere none."""
    if os.environ.get("MJDMPC_NO_AVX2") or platform.machine() not in ("x86_64", "AMD64"):
        return ()
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return ()
    for line in text.splitlines():
        if line.startswith("flags"):
            return (AVX2_FLAG,) if "avx2" in line.split() else ()
    return ()


def cache_dir() -> Path:
    """Where compiled libraries are kept."""
    if os.environ.get("MJDMPC_CACHE"):
        return Path(os.environ["MJDMPC_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "mjdmpc"


@functools.cache
def compiler() -> tuple[str, str]:
    """(path, version line) of the C compiler; raises CompilerError if there is none."""
    for name in filter(None, (os.environ.get("CC"), "cc", "gcc", "clang")):
        path = shutil.which(name)
        if path:
            out = subprocess.run([path, "--version"], capture_output=True, text=True, timeout=30)
            return path, (out.stdout.splitlines() or ["unknown"])[0]
    raise CompilerError(
        "no C compiler found ($CC, cc, gcc, clang): install one (Debian: apt install gcc) "
        "or choose the Python solver (Solver.GAUSS_NEWTON)"
    )


def load_generated(
    name: str, functions: list, source: str, generator: str, preamble: str = ""
) -> ctypes.CDLL:
    """:func:`load` of the C that CasADi generates for ``functions`` (one ``CodeGenerator``
    named ``generator``, no header), followed by the hand-written ``source`` that calls it."""
    gen = ca.CodeGenerator(generator, {"with_header": False})
    for f in functions:
        gen.add(f)
    return load(name, preamble + gen.dump() + "\n" + source)


def pointer(array, kind=ctypes.c_double):
    """A ctypes pointer to a contiguous numpy array's data (the array must outlive the call)."""
    return array.ctypes.data_as(ctypes.POINTER(kind))


def address(array) -> int:
    """The address of a contiguous numpy array's data, for an argument declared
    ``ctypes.c_void_p`` (the array must outlive the call, and have the C side's type). Half the
    cost of :func:`pointer`: the calls made every Jacobi iteration take it."""
    return array.ctypes.data


def load(name: str, source: str) -> ctypes.CDLL:
    """The shared library built from the C ``source`` (compiled once, then cached).

    Raises:
        CompilerError: no compiler, the build failed, the cache cannot be written, or the
            library does not load.
    """
    try:
        return _load(name, source)
    except OSError as e:
        raise CompilerError(f"{name}: {e} (cache: {cache_dir()}, set $MJDMPC_CACHE)") from e


def _load(name: str, source: str) -> ctypes.CDLL:
    cc, version = compiler()
    flags = (*CC_FLAGS, *cpu_flags(), OPENMP_FLAG)
    key = hashlib.sha256("\0".join((source, cc, version, *flags)).encode()).hexdigest()[:20]
    directory = cache_dir()
    target = directory / f"{name}-{key}.so"
    if not target.exists():
        directory.mkdir(parents=True, exist_ok=True)
        with _locked(target.with_suffix(".lock")):
            if not target.exists():  # another process may have built it while this one waited
                _build(cc, name, source, directory, target)
    os.environ.setdefault("OMP_WAIT_POLICY", OMP_WAIT_POLICY)
    return ctypes.CDLL(str(target))


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """Holds an exclusive ``flock`` on ``path`` (created if missing) for the block: one build
    of a library at a time across processes. The lock goes with the file descriptor, so a
    builder that dies releases it."""
    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _build(cc: str, name: str, source: str, directory: Path, target: Path) -> None:
    log.info("compiling %s with %s (first use; cached in %s)", name, cc, directory)
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        src = Path(tmp) / f"{name}.c"
        src.write_text(source)
        out = Path(tmp) / f"{name}.so"
        attempts = ([*cpu_flags(), OPENMP_FLAG], [OPENMP_FLAG], [])
        for extra in dict.fromkeys(map(tuple, attempts)):  # each distinct one, in order
            run = _compile(cc, list(extra), src, out, name)
            if run.returncode == 0:
                break
        if run.returncode != 0:
            raise CompilerError(f"{cc} failed on {name} ({run.returncode}):\n{run.stderr}")
        os.replace(out, target)


def _compile(cc: str, extra: list[str], src: Path, out: Path, name: str):
    try:
        return subprocess.run(
            [cc, *CC_FLAGS, *extra, str(src), "-o", str(out), "-lm"],
            capture_output=True,
            text=True,
            timeout=COMPILE_TIMEOUT_S,
        )
    except subprocess.TimeoutExpired as e:
        raise CompilerError(f"{cc} took over {COMPILE_TIMEOUT_S:.0f} s on {name}") from e
