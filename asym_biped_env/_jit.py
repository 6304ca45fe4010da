"""The one place that knows numba: how the simulation kernels are compiled.

Every kernel is ``@jit`` (or ``@jit(parallel=True)`` for the loops over robots):
``numba.njit`` with

* ``cache=True``: the machine code persists in numba's on-disk cache, so only the first
  process on a machine compiles (about a minute and a half, announced by one line on
  stderr); later processes load it in about a second.
  numba checks a cached kernel against its own source file only, not against the kernels
  it calls in other files, so the cache lives in a directory named after a hash of every
  kernel source of the package (:func:`cache_directory`): any change compiles afresh;
* ``error_model="numpy"``: a division by zero gives inf / nan as in numpy, so a physical
  failure (a singular system, a state that blew up) comes back as a result, never as an
  exception raised inside compiled code;
* ``nogil=True``: the kernels release the GIL;
* ``parallel=True`` loops over robots run on numba's OpenMP threads, with
  ``OMP_WAIT_POLICY=PASSIVE`` unless it is set already (spinning threads stall when the
  other cores are busy).

``NUMBA_DISABLE_JIT=1`` runs the same source as plain Python (``prange`` is ``range``): slow,
but every line can be stepped through, and the tests compare both. Small helpers on the hot
path are ``@jit(inline=True)``: inlined at numba's level. A robot's many arrays (its
parameters and work memory) are ``borrow``-ed views, which numba does not reference-count.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import pathlib
import sys
from collections.abc import Callable
from typing import Any, TypeVar, cast, overload

import numba
from numba.extending import intrinsic

__all__ = ["jit", "prange", "JIT_ENABLED", "cache_directory", "batch_threads", "SERIAL_BATCH", "borrow",
           "cut_vector", "cut_matrix"]

prange = numba.prange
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


_CONFIG.CACHE_DIR = str(cache_directory())  # read when each kernel's cache is created
# numba's parallel loops run on OpenMP. Its default, spinning threads, is slow whenever the
# other cores are busy (a learner, another process): a batch of 2 robots took 0.6 ms instead
# of 0.02 ms with one core loaded. Passive waiting, unless the user chose otherwise.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


# Waking the passive OpenMP threads costs about 0.1 ms per parallel loop that follows a pause
# (measured here: a batched kinematics call of 3 robots took 122 us on 2 threads, 10 us on 1),
# more than a small batch of kinematics or impacts costs (about 0.4 us per robot); such
# batches, as a reset's Newton solve makes, run on the calling thread. From 64 robots on, the
# threads pay in loops of calls (bench_dynamics: 64 robots in 25 us on 2 threads).
SERIAL_BATCH = 64


@contextlib.contextmanager
def batch_threads(n_items: int, serial_below: int = SERIAL_BATCH):
    """The parallel loops inside run on the calling thread alone when the batch has fewer
    than ``serial_below`` items (numba's thread count is thread-local and restored after)."""
    if n_items >= serial_below or not JIT_ENABLED:
        yield
        return
    previous = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(previous)


_Function = TypeVar("_Function", bound=Callable[..., Any])


@overload
def jit(fn: _Function, *, parallel: bool = False, inline: bool = False) -> _Function: ...
@overload
def jit(fn: None = None, *, parallel: bool = False, inline: bool = False) -> Callable[[_Function], _Function]: ...


def jit(fn=None, *, parallel: bool = False, inline: bool = False):
    """``numba.njit`` with the project's settings (see the module docstring); ``inline``
    inlines a small helper into its callers at numba's level.

    Typed as returning the function itself: a kernel takes the arguments and returns the
    values of its Python source, compiled (a numba ``Dispatcher``) or not (``NUMBA_DISABLE_JIT=1``)."""
    decorate = numba.njit(cache=True, nogil=True, error_model="numpy", parallel=parallel,
                          inline="always" if inline else "never")
    return decorate if fn is None else decorate(fn)


@intrinsic
def _borrow(typingctx, array):
    def codegen(context, builder, signature, args):
        source = context.make_array(signature.args[0])(context, builder, value=args[0])
        view = context.make_array(signature.return_type)(context, builder)
        context.populate_array(view, data=source.data, shape=source.shape, strides=source.strides,
                               itemsize=source.itemsize, meminfo=None, parent=None)
        return view._getvalue()

    return array(array), codegen


def _same(array):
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
def cut_vector(memory, start, n):
    """The view memory[start:start + n] of a work-memory array, borrowed; and the next start."""
    end = start + n
    return borrow(memory[start:end]), end


@jit(inline=True)
def cut_matrix(memory, start, rows, cols):
    """The (rows, cols) view of memory[start:], borrowed; and the next start."""
    end = start + rows * cols
    return borrow(memory[start:end].reshape(rows, cols)), end


class _FirstCompileNotice(numba.core.event.Listener):
    """Prints one line when numba starts compiling one of the package's kernels (a cache miss:
    the first use of these sources on this machine), then stays silent."""

    announced = False

    def on_start(self, event):
        module = getattr(getattr(event.data.get("dispatcher"), "py_func", None), "__module__", "") or ""
        if not self.announced and module.startswith("asym_biped_env"):
            type(self).announced = True
            print(f"asym-biped: compiling the simulation kernels for this machine (two to three minutes); this "
                  f"happens once, they are cached in {_CONFIG.CACHE_DIR}", file=sys.stderr, flush=True)

    def on_end(self, event):
        pass


numba.core.event.register("numba:compile", _FirstCompileNotice())
