"""The one place that knows numba: how the simulation kernels are compiled.

Every kernel is ``@jit`` (or ``@jit(parallel=True)`` for the loops over robots):
``numba.njit`` with

* ``cache=True``: the machine code persists in numba's on-disk cache, so only the first
  process on a machine compiles (about a minute); later processes load it in about a second.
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
but every line can be stepped through, and the tests compare both.
"""

from __future__ import annotations

import hashlib
import os
import pathlib
import sys
import time

import numba

__all__ = ["jit", "prange", "JIT_ENABLED", "announce_first_compile", "cache_directory"]

prange = numba.prange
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


numba.config.CACHE_DIR = str(cache_directory())  # read when each kernel's cache is created
# numba's parallel loops run on OpenMP. Its default, spinning threads, is slow whenever the
# other cores are busy (a learner, another process): a batch of 2 robots took 0.6 ms instead
# of 0.02 ms with one core loaded. Passive waiting, unless the user chose otherwise.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def jit(fn=None, *, parallel: bool = False, inline: bool = False):
    """``numba.njit`` with the project's settings (see the module docstring); ``inline``
    inlines a small helper into its callers at numba's level (it takes big tuples apart)."""
    decorate = numba.njit(cache=True, nogil=True, error_model="numpy", parallel=parallel,
                          inline="always" if inline else "never")
    return decorate if fn is None else decorate(fn)


_announced = False


def announce_first_compile(what: str) -> float | None:
    """Print one line before the kernels are compiled for the first time on this machine
    (their cache directory is still empty).

    Returns the time the announcement was made (``perf_counter``), or None when numba's
    cache already holds kernels of these sources (or the JIT is disabled).
    """
    global _announced
    if _announced:
        return None
    _announced = True
    directory = pathlib.Path(numba.config.CACHE_DIR)
    if not JIT_ENABLED or (directory.is_dir() and any(directory.rglob("*.nbi"))):
        return None
    print(f"asym-biped: compiling the {what} for this machine; this happens once and is cached "
          f"on disk (about a minute)", file=sys.stderr, flush=True)
    return time.perf_counter()
