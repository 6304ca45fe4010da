"""The one place that knows numba: how the simulation kernels are compiled.

Every kernel is ``@jit``: ``numba.njit`` with

* ``cache=True``: the machine code persists in numba's on-disk cache, so only the first
  process on a machine compiles; later processes load it in about a second.
  numba checks a cached kernel against its own source file only, not against the kernels
  it calls in other files, so the cache lives in a directory named after a hash of every
  kernel source of the package (:func:`cache_directory`): any change compiles afresh;
* ``error_model="numpy"``: a division by zero gives inf / nan as in numpy, so a physical
  failure (a singular system, a state that blew up) comes back as a result, never as an
  exception raised inside compiled code;
* ``nogil=True``: the kernels release the GIL, so a batch of robots runs one serial kernel
  on several threads at once (:func:`run_batch`).

The kernels that Python calls (the *entry kernels*) declare their one signature
(``@jit(signature=...)``): each compiles exactly once, and a call with other argument types
is an error, never a second compile. The first use on a machine compiles all of them at once
(:func:`ensure_compiled`), spread over the cores in worker processes
(``python -m asym_biped_env._compile``), with a line per kernel and the time elapsed; every
command after that loads them from the cache.

``NUMBA_DISABLE_JIT=1`` runs the same source as plain Python: slow, but every line can be
stepped through, and the tests compare both. Small helpers on the hot path are
``@jit(inline=True)``: inlined at numba's level. A robot's many arrays (its parameters and
work memory) are ``borrow``-ed views, which numba does not reference-count.
"""

from __future__ import annotations

import concurrent.futures
import hashlib
import os
import pathlib
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any, NamedTuple, TypeVar, cast, overload

import numba
import numpy as np
from numba.extending import intrinsic
from numpy.typing import NDArray

__all__ = ["jit", "F8", "I8", "BOOL", "f8", "i8", "kernel_array", "signature", "named_tuple", "JIT_ENABLED",
           "cache_directory", "ensure_compiled", "compile_kernels", "ENTRY_KERNELS", "EntryKernel", "run_batch",
           "batch_thread_count", "SERIAL_BATCH", "borrow", "cut_vector", "cut_matrix"]

# numba sets its options at runtime (into the module's globals), out of a type checker's sight
_CONFIG: Any = numba.config
JIT_ENABLED = os.environ.get("NUMBA_DISABLE_JIT", "0") in ("", "0")
_PACKAGE = pathlib.Path(__file__).resolve().parent


def _kernel_sources_hash() -> str:
    """Hash of every source file of the package that defines compiled kernels."""
    digest = hashlib.sha256(numba.__version__.encode())
    for path in sorted(_PACKAGE.rglob("*.py")):
        text = path.read_bytes()
        if path.name == "_jit.py" or b"asym_biped_env._jit import" in text:
            digest.update(path.relative_to(_PACKAGE).as_posix().encode() + b"\0" + text)
    return digest.hexdigest()[:16]


def cache_directory() -> pathlib.Path:
    """Where the compiled kernels are cached: ``$NUMBA_CACHE_DIR`` (or the user's cache
    directory) / ``asym-biped-<hash of the kernel sources>``."""
    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "asym-biped")
    return pathlib.Path(base) / f"kernels-{_kernel_sources_hash()}"


_CACHE_DIRECTORY = cache_directory()  # of the sources this process imported
_CONFIG.CACHE_DIR = str(_CACHE_DIRECTORY)  # read when each kernel's cache is created
# A batch of robots runs one serial kernel on several threads at once, each on its own range
# of robots (the kernels release the GIL). Below this many robots a batch runs on the calling
# thread: handing work to a thread costs tens of microseconds, more than a small batch of
# kinematics or impacts (about 0.4 us per robot).
SERIAL_BATCH = 64


class _ProcessState:
    """What this process has set up: its worker threads (with the pid that made them) and
    whether every entry kernel is loaded."""

    pool: tuple[int, concurrent.futures.ThreadPoolExecutor] | None = None
    compiled = False


def batch_thread_count() -> int:
    """Threads a large batch runs on: ``NUMBA_NUM_THREADS`` (numba's default: the cores)."""
    return max(1, int(_CONFIG.NUMBA_NUM_THREADS)) if JIT_ENABLED else 1


def _thread_pool(workers: int) -> concurrent.futures.ThreadPoolExecutor:
    """The process's worker threads (made again in a forked child, whose threads are gone)."""
    if _ProcessState.pool is None or _ProcessState.pool[0] != os.getpid():
        pool = concurrent.futures.ThreadPoolExecutor(workers, thread_name_prefix="asym-biped")
        _ProcessState.pool = (os.getpid(), pool)
    return _ProcessState.pool[1]


def run_batch(kernel: Callable[..., Any], n: int, *args: Any) -> None:
    """``kernel(first, last, *args)`` over the robots 0..n-1: on the calling thread alone below
    :data:`SERIAL_BATCH` robots, else in ranges spread over :func:`batch_thread_count` threads.
    Each robot's numbers do not depend on the split."""
    ensure_compiled()
    threads = batch_thread_count()
    if n < SERIAL_BATCH or threads == 1:
        kernel(0, n, *args)
        return
    # 4 ranges per thread, taken by whichever thread is free: robots whose steps end early balance
    bounds = np.linspace(0, n, 4 * threads + 1).astype(np.int64)
    pool = _thread_pool(threads)
    for future in [pool.submit(kernel, bounds[i], bounds[i + 1], *args) for i in range(bounds.size - 1)]:
        future.result()


_Function = TypeVar("_Function", bound=Callable[..., Any])

# The types of the entry kernels' signatures: C-contiguous writeable arrays of float64 and
# int64 (``f8(2)``: a matrix), and scalars.
F8, I8, BOOL = numba.types.float64, numba.types.int64, numba.types.boolean


def f8(ndim: int) -> Any:
    return numba.types.Array(numba.types.float64, ndim, "C")


def i8(ndim: int) -> Any:
    return numba.types.Array(numba.types.int64, ndim, "C")


def kernel_array(a: Any, dtype: type = np.float64) -> NDArray[Any]:
    """``a`` as an entry kernel's signature takes it: ``dtype``, C-contiguous and writeable (a
    read-only view, such as a broadcast, is copied; an array that already fits is ``a``)."""
    return np.require(a, dtype=dtype, requirements=("C_CONTIGUOUS", "WRITEABLE"))


def signature(*args: Any, returns: Any = None) -> Any:
    """A kernel's signature: its argument types, and what it returns (nothing by default)."""
    return (numba.types.void if returns is None else returns)(*args)


def named_tuple(cls: type, *members: Any) -> Any:
    """The type of a NamedTuple ``cls`` of the given member types."""
    return numba.types.NamedTuple(members, cls)


class EntryKernel(NamedTuple):
    """A kernel that Python calls, with its one signature and its rough compile cost (s, on
    one core), by which the first compile spreads the kernels over worker processes."""

    name: str
    dispatcher: Any
    signature: Any
    cost: float


ENTRY_KERNELS: list[EntryKernel] = []


@overload
def jit(fn: _Function, *, inline: bool = False, signature: Any = None, cost: float = 1.0) -> _Function: ...
@overload
def jit(fn: None = None, *, inline: bool = False, signature: Any = None,
        cost: float = 1.0) -> Callable[[_Function], _Function]: ...


def jit(fn: Callable[..., Any] | None = None, *, inline: bool = False, signature: Any = None,
        cost: float = 1.0) -> Any:
    """``numba.njit`` with the project's settings (see the module docstring); ``inline``
    inlines a small helper into its callers at numba's level; ``signature`` (numba types)
    makes an entry kernel, compiled once for exactly those argument types.

    Typed as returning the function itself: a kernel takes the arguments and returns the
    values of its Python source, compiled (a numba ``Dispatcher``) or not (``NUMBA_DISABLE_JIT=1``)."""
    decorate = numba.njit(cache=True, nogil=True, error_model="numpy", inline="always" if inline else "never")

    def register(function: Callable[..., Any]) -> Any:  # a numba Dispatcher (or the function, interpreted)
        dispatcher = decorate(function)
        if signature is not None and JIT_ENABLED:
            name = f"{function.__module__.removeprefix('asym_biped_env.')}.{function.__qualname__}"
            ENTRY_KERNELS.append(EntryKernel(name, dispatcher, signature, cost))
            if _ProcessState.compiled:  # the cache is complete: load it now, and allow no other signature
                _load(ENTRY_KERNELS[-1])
        return dispatcher

    return register if fn is None else register(fn)


def _load(kernel: EntryKernel) -> None:
    kernel.dispatcher.compile(kernel.signature)
    kernel.dispatcher.disable_compile()


def compile_kernels(kernels: list[EntryKernel], log: Callable[[str], None] | None = None) -> None:
    """Compile (or load from the cache) each kernel for its signature, with a line per kernel."""
    for kernel in kernels:
        start = time.perf_counter()
        kernel.dispatcher.compile(kernel.signature)
        if log is not None:
            log(f"{kernel.name} in {time.perf_counter() - start:.1f} s")


def _complete_marker() -> pathlib.Path:
    """Written once every entry kernel is in the cache."""
    return _CACHE_DIRECTORY / "complete"


def ensure_compiled() -> None:
    """Make sure the cache holds every entry kernel, then load them all (once per process).

    On a machine's first use the kernels compile in worker processes, one per core
    (``asym_biped_env._compile``), each printing its kernels as they finish; a file lock
    keeps processes that start together from compiling twice."""
    if _ProcessState.compiled or not JIT_ENABLED or os.environ.get(_WORKER_VARIABLE) is not None:
        return  # a worker compiles its own share (asym_biped_env._compile)
    if not _complete_marker().exists():
        _compile_in_workers()
    _ProcessState.compiled = True
    for kernel in ENTRY_KERNELS:
        _load(kernel)


_WORKER_VARIABLE = "ASYM_BIPED_COMPILE_WORKER"


def _compile_in_workers() -> None:
    directory = _CACHE_DIRECTORY
    directory.mkdir(parents=True, exist_ok=True)
    with open(directory / "lock", "a") as lock:
        _lock(lock)
        if _complete_marker().exists():  # another process compiled them while this one waited
            return
        workers = min(batch_thread_count(), len(ENTRY_KERNELS))
        start = time.perf_counter()
        print(f"asym-biped: compiling the simulation kernels for this machine on {workers} "
              f"process{'es' if workers > 1 else ''}, once; they are cached in {directory}",
              file=sys.stderr, flush=True)
        runs = [subprocess.Popen([sys.executable, "-m", "asym_biped_env._compile", str(i), str(workers)],
                                 env={**os.environ, _WORKER_VARIABLE: str(i)}) for i in range(workers)]
        codes = [run.wait() for run in runs]  # every worker, even after one failed
        if all(code == 0 for code in codes):
            _complete_marker().write_text(f"{time.perf_counter() - start:.1f} s\n")
            print(f"asym-biped: compiled in {time.perf_counter() - start:.0f} s", file=sys.stderr, flush=True)
        else:
            print("asym-biped: a compile worker failed (above); compiling here instead", file=sys.stderr, flush=True)


def _lock(file: Any) -> None:
    """An exclusive lock on an open file, released when it closes (a no-op without fcntl)."""
    try:
        import fcntl
    except ImportError:  # Windows: processes started together may compile twice
        return
    fcntl.flock(file.fileno(), fcntl.LOCK_EX)


# numba's typing and lowering objects (its typing context, array type, LLVM builder) have no static types here
@intrinsic
def _borrow(typingctx: Any, array: Any) -> tuple[Any, Callable[..., Any]]:
    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        source = context.make_array(signature.args[0])(context, builder, value=args[0])
        view = context.make_array(signature.return_type)(context, builder)
        context.populate_array(view, data=source.data, shape=source.shape, strides=source.strides,
                               itemsize=source.itemsize, meminfo=None, parent=None)
        return view._getvalue()

    return array(array), codegen


def _same(array: NDArray[Any]) -> NDArray[Any]:
    return array


# numba reference-counts every array it hands on: an atomic increment and decrement of the
# array's owner for each array of a tuple passed into a function, bound to a name in an
# inlined helper, or taken out of the tuple. With the 36 arrays of a robot's PhaseParams, that
# was 41 % of the time of a walking step (perf, 256 robots on one thread). A borrowed view has
# no owner (numba skips the atomic for it): it is valid only while the array it views lives,
# as the batch arrays of a kernel's arguments do for the whole call.
# Cast to a plain function: mypy would see numba's intrinsic as a call at typing time.
borrow = cast(Callable[[Any], Any], _borrow if JIT_ENABLED else _same)
"""``borrow(a)``: the same array, not reference-counted: a view that does not keep ``a``'s
memory alive (interpreted: ``a`` itself)."""


@jit(inline=True)
def cut_vector(memory: NDArray[np.float64], start: int, n: int) -> tuple[NDArray[np.float64], int]:
    """The view memory[start:start + n] of a work-memory array, borrowed; and the next start."""
    end = start + n
    return borrow(memory[start:end]), end


@jit(inline=True)
def cut_matrix(memory: NDArray[np.float64], start: int, rows: int, cols: int) -> tuple[NDArray[np.float64], int]:
    """The (rows, cols) view of memory[start:], borrowed; and the next start."""
    end = start + rows * cols
    return borrow(memory[start:end].reshape(rows, cols)), end
