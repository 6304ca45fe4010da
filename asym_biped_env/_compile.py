"""``python -m asym_biped_env._compile I N``: worker I of N of a machine's first compile.

:func:`asym_biped_env._jit.ensure_compiled` starts N of these at once, one per core. Each
imports every module that defines entry kernels, takes its share of them (the largest
compile costs first, each to the least loaded worker), compiles them into numba's cache and
prints one line per kernel with the time it took and the time elapsed since the worker
started. The process that started them then loads every kernel from the cache.
"""

from __future__ import annotations

import sys
import time

from asym_biped_env import _jit

# Every module that defines entry kernels (importing one registers its kernels).
KERNEL_MODULES = ("asym_biped_env.model.kernels", "asym_biped_env.hybrid.step")


def shares(kernels: list[_jit.EntryKernel], workers: int) -> list[list[_jit.EntryKernel]]:
    """The kernels of each worker: the kernels of a group together (a kernel without one is
    its own), the largest groups first, each to the least loaded worker; within a worker the
    largest kernels first."""
    groups: dict[str, list[_jit.EntryKernel]] = {}
    for kernel in kernels:
        groups.setdefault(kernel.group or kernel.name, []).append(kernel)
    out: list[list[_jit.EntryKernel]]
    loads, out = [0.0] * workers, [[] for _ in range(workers)]
    for group in sorted(groups.values(), key=lambda g: -sum(k.cost for k in g)):
        i = loads.index(min(loads))
        loads[i] += sum(k.cost for k in group)
        out[i].extend(group)
    return [sorted(share, key=lambda k: -k.cost) for share in out]


def main(argv: list[str]) -> int:
    index, workers = int(argv[0]), int(argv[1])
    start = time.perf_counter()
    for module in KERNEL_MODULES:
        __import__(module)
    mine = shares(_jit.ENTRY_KERNELS, workers)[index]

    def log(line: str) -> None:
        print(f"asym-biped:   [{index + 1}/{workers}] {line} ({time.perf_counter() - start:.0f} s elapsed)",
              file=sys.stderr, flush=True)

    log(f"compiling {', '.join(k.name for k in mine)}")
    _jit.compile_kernels(mine, log)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
