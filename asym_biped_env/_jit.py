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

numba links the whole code of every jitted function a kernel calls into that kernel, and
optimises and generates it again there, so each level of a call tree costs as much as
everything below it, and a callee shared by two kernels compiles in both. The large kernels
of a walking step therefore call one another through their addresses instead
(:func:`native_address`, :func:`native_caller`): each compiles once, on its own, and the first
compile spreads them over the cores. A tuple of arrays passes by reference (:func:`by_reference`,
:func:`dereference`): one pointer instead of its hundreds of flattened fields. A *native*
kernel (``@jit(signature=..., native=True)``) is one that only compiled code calls: it has no
Python wrapper. Views are made directly (:func:`view`) and arrays copied by loops
(:func:`copy_into`): a reshape or a slice assignment compiles an error path with message
formatting at every use.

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

__all__ = ["jit", "F8", "I8", "BOOL", "f8", "i8", "kernel_array", "signature", "tuple_of", "named_tuple", "JIT_ENABLED",
           "cache_directory", "ensure_compiled", "compile_kernels", "ENTRY_KERNELS", "EntryKernel", "run_batch",
           "batch_thread_count", "SERIAL_BATCH", "borrow", "view", "cut_vector", "cut_matrix", "copy_into",
           "by_reference", "dereference", "reference", "native_address", "native_caller"]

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


def tuple_of(*members: Any) -> Any:
    """The type of a tuple of the given member types (a kernel's several return values)."""
    return numba.types.Tuple(members)


def named_tuple(cls: type, *members: Any) -> Any:
    """The type of a NamedTuple ``cls`` of the given member types."""
    return numba.types.NamedTuple(members, cls)


class EntryKernel(NamedTuple):
    """A kernel called from Python (or, if native, from other kernels), with its one signature
    and its rough compile cost (s, on one core), by which the first compile spreads the kernels
    over worker processes; the kernels of one ``group`` (those that share a large callee, which
    a worker compiles once for all of them) go to the same worker."""

    name: str
    dispatcher: Any
    signature: Any
    cost: float
    group: str = ""


ENTRY_KERNELS: list[EntryKernel] = []


@overload
def jit(fn: _Function, *, inline: bool = False, signature: Any = None, cost: float = 1.0,
        native: bool = False, group: str = "") -> _Function: ...
@overload
def jit(fn: None = None, *, inline: bool = False, signature: Any = None, cost: float = 1.0,
        native: bool = False, group: str = "") -> Callable[[_Function], _Function]: ...


def jit(fn: Callable[..., Any] | None = None, *, inline: bool = False, signature: Any = None,
        cost: float = 1.0, native: bool = False, group: str = "") -> Any:
    """``numba.njit`` with the project's settings (see the module docstring); ``inline``
    inlines a small helper into its callers at numba's level; ``signature`` (numba types)
    makes an entry kernel, compiled once for exactly those argument types; ``native`` makes
    it one that only other kernels call, through its address (:func:`native_address`,
    :func:`native_caller`): it has no Python wrapper; ``cost`` and ``group`` place it in the
    first compile (:class:`EntryKernel`).

    Typed as returning the function itself: a kernel takes the arguments and returns the
    values of its Python source, compiled (a numba ``Dispatcher``) or not (``NUMBA_DISABLE_JIT=1``)."""
    njit: Any = numba.njit  # its stubs omit the wrapper options
    decorate = njit(cache=True, nogil=True, error_model="numpy", inline="always" if inline else "never",
                    no_cpython_wrapper=native, no_cfunc_wrapper=native)

    def register(function: Callable[..., Any]) -> Any:  # a numba Dispatcher (or the function, interpreted)
        dispatcher = decorate(function)
        if signature is not None and JIT_ENABLED:
            name = f"{function.__module__.removeprefix('asym_biped_env.')}.{function.__qualname__}"
            ENTRY_KERNELS.append(EntryKernel(name, dispatcher, signature, cost, group))
            if _ProcessState.compiled:  # the cache is complete: load it now, and allow no other signature
                _load(ENTRY_KERNELS[-1])
        return _NativeKernel(dispatcher) if native and JIT_ENABLED else dispatcher

    return register if fn is None else register(fn)


class _NativeKernel:
    """A native kernel as Python sees it: compiled code calls it by its address
    (:func:`native_address`); Python cannot (it has no Python wrapper)."""

    def __init__(self, dispatcher: Any) -> None:
        self.dispatcher = dispatcher
        self.__doc__ = dispatcher.py_func.__doc__

    def __call__(self, *args: Any) -> Any:
        raise TypeError(f"{self.dispatcher.py_func.__qualname__} is a native kernel: compiled code calls it through "
                        "its address (_jit.native_address, _jit.native_caller), Python cannot")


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
        return _unowned_array(context, builder, signature.args[0], args[0])

    return array(array), codegen


def _unowned_array(context: Any, builder: Any, array_type: Any, value: Any) -> Any:
    """The array ``value`` with no owner (meminfo and parent null): numba skips its reference counts."""
    source = context.make_array(array_type)(context, builder, value=value)
    view = context.make_array(array_type)(context, builder)
    context.populate_array(view, data=source.data, shape=source.shape, strides=source.strides,
                           itemsize=source.itemsize, meminfo=None, parent=None)
    return view._getvalue()


def _same(value: Any) -> Any:
    return value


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


@intrinsic
def _view(typingctx: Any, memory: Any, start: Any, shape: Any) -> tuple[Any, Callable[..., Any]]:
    """A C-contiguous float64 view of ``shape`` at memory[start:] (memory: a C-contiguous
    float64 array), made directly: no reshape, so no error path to compile."""
    contiguous = isinstance(memory, numba.types.Array) and memory.layout == "C" and memory.dtype == F8
    if not (contiguous and isinstance(start, numba.types.Integer) and isinstance(shape, numba.types.UniTuple)):
        raise numba.core.errors.TypingError(f"view(memory, start, shape) takes a C-contiguous float64 array, an "
                                            f"integer and a tuple of integers, found {memory}, {start}, {shape}")
    result = numba.types.Array(F8, shape.count, "C")

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        source = context.make_array(memory)(context, builder, value=args[0])
        dims = [builder.extract_value(args[2], i) for i in range(shape.count)]
        itemsize = context.get_constant(numba.types.intp, 8)
        strides = [itemsize]
        for dim in reversed(dims[1:]):
            strides.insert(0, builder.mul(strides[0], dim))
        view = context.make_array(result)(context, builder)
        context.nrt.incref(builder, memory, args[0])  # the view keeps the memory alive
        context.populate_array(view, data=builder.gep(source.data, [args[1]]), shape=dims, strides=strides,
                               itemsize=itemsize, meminfo=source.meminfo, parent=None)
        return view._getvalue()

    return result(memory, start, shape), codegen


def _view_interpreted(memory: NDArray[np.float64], start: int, shape: tuple[int, ...]) -> NDArray[np.float64]:
    return memory[start:start + int(np.prod(shape))].reshape(shape)


view = cast(Callable[..., NDArray[np.float64]], _view if JIT_ENABLED else _view_interpreted)
"""``view(memory, start, shape)``: the C-contiguous view of ``shape`` at ``memory[start:]`` of a
C-contiguous float64 array, which keeps the memory alive (interpreted: the reshaped slice)."""


@jit(inline=True)
def cut_vector(memory: NDArray[np.float64], start: int, n: int) -> tuple[NDArray[np.float64], int]:
    """The view memory[start:start + n] of a work-memory array, borrowed; and the next start."""
    return borrow(view(memory, start, (n,))), start + n


@jit(inline=True)
def cut_matrix(memory: NDArray[np.float64], start: int, rows: int, cols: int) -> tuple[NDArray[np.float64], int]:
    """The (rows, cols) view of memory[start:], borrowed; and the next start."""
    return borrow(view(memory, start, (rows, cols))), start + rows * cols


@jit(inline=True)
def copy_into(target: NDArray[np.float64], source: NDArray[np.float64]) -> None:
    """target[:] = source for vectors of the same length, as a loop (numba's slice assignment
    compiles a shape-mismatch error, with its message formatting, at every use)."""
    for i in range(target.size):
        target[i] = source[i]


# ------------------------------------------------------------------ calls by reference and by address
# A kernel called from other kernels is compiled once, on its own, and called through its
# address (``native_address``), never linked into its callers: numba links a callee's whole
# code into every caller's module and optimises and generates it again there, so each level of
# a call tree cost as much as everything under it. A tuple of arrays passes by reference
# (``by_reference``): one pointer, not its hundreds of flattened fields.
@intrinsic
def _by_reference(typingctx: Any, value: Any) -> tuple[Any, Callable[..., Any]]:
    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        model = context.data_model_manager[value]
        pointer = numba.core.cgutils.alloca_once(builder, model.get_data_type())
        builder.store(model.as_data(builder, args[0]), pointer)
        return pointer

    return numba.types.CPointer(value)(value), codegen


@intrinsic
def _dereference(typingctx: Any, pointer: Any) -> tuple[Any, Callable[..., Any]]:
    if not isinstance(pointer, numba.types.CPointer):
        raise numba.core.errors.TypingError(f"dereference takes a by_reference pointer, found {pointer}")
    value = pointer.dtype

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        loaded = context.data_model_manager[value].from_data(builder, builder.load(args[0]))
        for i, member in enumerate(getattr(value, "types", ())):
            if isinstance(member, numba.types.Array):
                array = _unowned_array(context, builder, member, builder.extract_value(loaded, i))
                loaded = builder.insert_value(loaded, array, i)
        return loaded

    return value(pointer), codegen


by_reference = cast(Callable[[Any], Any], _by_reference if JIT_ENABLED else _same)
"""``by_reference(t)``: a pointer to a tuple ``t`` (of arrays and scalars), valid for as long as
the function that made it runs (interpreted: ``t`` itself)."""
dereference = cast(Callable[[Any], Any], _dereference if JIT_ENABLED else _same)
"""``dereference(p)``: the tuple that ``p`` points to, its arrays borrowed (interpreted: ``p``)."""


def reference(value_type: Any) -> Any:
    """The type of :func:`by_reference` of a value of ``value_type``."""
    return numba.types.CPointer(value_type)


_INTERPRETED_NATIVE: list[Callable[..., Any]] = []  # NUMBA_DISABLE_JIT: the "addresses" index this


def native_address(kernel: Callable[..., Any]) -> int:
    """The address of an entry kernel (``@jit(signature=...)``, native or not) for
    :func:`native_caller` (interpreted: its index in a table of the Python functions)."""
    if not JIT_ENABLED:
        if kernel not in _INTERPRETED_NATIVE:
            _INTERPRETED_NATIVE.append(kernel)
        return _INTERPRETED_NATIVE.index(kernel)
    ensure_compiled()
    dispatcher: Any = kernel.dispatcher if isinstance(kernel, _NativeKernel) else kernel
    (result,) = dispatcher.overloads.values()
    return int(result.library.get_pointer_to_function(result.fndesc.llvm_func_name))


def native_caller(name: str, kernel_signature: Any) -> Callable[..., Any]:
    """``call(address, *args)``: a call of the native kernel at ``address`` (an int64 from
    :func:`native_address`), whose signature is ``kernel_signature``; the arguments' types
    must be exactly the signature's. ``name`` (an identifier) names the caller in numba's typing."""
    if not JIT_ENABLED:
        return lambda address, *args: _INTERPRETED_NATIVE[address](*args)
    arity = len(kernel_signature.args)

    def typer(typingctx: Any, address: Any, *args: Any) -> tuple[Any, Callable[..., Any]]:
        if address != I8 or tuple(args) != tuple(kernel_signature.args):
            raise numba.core.errors.TypingError(f"a native call of {kernel_signature} takes (int64, "
                                                f"{', '.join(map(str, kernel_signature.args))}), found "
                                                f"({address}, {', '.join(map(str, args))})")
        return kernel_signature.return_type(I8, *args), _native_call_codegen(kernel_signature)

    names = ", ".join(f"a{i}" for i in range(arity))
    namespace: dict[str, Any] = {"typer": typer}
    exec(f"def call_{name}(typingctx, address, {names}):\n    return typer(typingctx, address, {names})", namespace)
    return cast(Callable[..., Any], intrinsic(namespace[f"call_{name}"]))


def _native_call_codegen(kernel_signature: Any) -> Callable[..., Any]:
    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        convention, cgutils = context.call_conv, numba.core.cgutils
        function_type = convention.get_function_type(kernel_signature.return_type, kernel_signature.args)
        function = builder.inttoptr(args[0], function_type.as_pointer())
        return_type = convention.get_return_type(kernel_signature.return_type).pointee
        returned = cgutils.alloca_once(builder, return_type)
        builder.store(cgutils.get_null_value(return_type), returned)
        exception = cgutils.alloca_once(builder, numba.core.callconv.excinfo_ptr_t, name="excinfo")
        packed = list(convention._get_arg_packer(kernel_signature.args).as_arguments(builder, args[1:]))
        code = builder.call(function, [returned, exception, *packed])
        status = convention._get_return_status(builder, code, builder.load(exception))
        with cgutils.if_unlikely(builder, status.is_error):
            convention.return_status_propagate(builder, status)
        return context.get_returned_value(builder, kernel_signature.return_type, builder.load(returned))

    return codegen
