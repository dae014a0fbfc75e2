"""Memory of a batch of relaxations: XLA's estimate, what is available, and
the chunk size a batch that does not fit runs in.

Contract
--------
``fit_line(lower)`` compiles ``lower(b)`` (a :class:`jax.stages.Lowered`
program of batch size b) at the :data:`PROBE_SIZES` and returns a
:class:`MemoryEstimate`: ``fixed + per_member * B`` bytes, the line through
XLA's own plan of the compiled program (``Compiled.memory_analysis()``:
``argument_size_in_bytes + output_size_in_bytes + temp_size_in_bytes -
alias_size_in_bytes``), or None where the backend offers no analysis.
``available_bytes()`` is the memory a computation can still take: on an
accelerator its allocator's ``bytes_limit - bytes_in_use``
(``jax.local_devices()[0].memory_stats()``), on a CPU ``MemAvailable`` of
/proc/meminfo (bounded by the process's cgroup limit where it has one;
fallback ``os.sysconf``). ``chunk_size(size, estimate, available,
max_batch)`` is the number of members one call may take: the whole batch
when its estimated peak is within :data:`MEMORY_FRACTION` of what is
available, else the largest power of two that is; it raises MemoryError,
with the numbers, when not even one member is.

:func:`~adhesive_shell.solve.relax` uses these (its docstring: "Splitting");
the estimate of a relaxation is
:func:`~adhesive_shell.solve.memory_estimate`. Measured at the paper's mesh
(benchmarks/results/RESULTS.md, "Memory"): 0.98 MiB per member in float64,
0.49 MiB in float32; the line through B = 1 and 2 lies 1% to 12% above
XLA's plan of every batch measured (1 to 4096), and a run's own resident
peak matched its planned outputs and temporaries (238 against 236 MiB for
256 shells in float64).
"""

from __future__ import annotations

import dataclasses
import math
import os

import jax

__all__ = ["MemoryEstimate", "fit_line", "available_bytes", "chunk_size", "MEMORY_FRACTION",
           "ESTIMATE_MIN_BATCH", "PROBE_SIZES"]

#: Share of the available memory a batch may plan to use. The estimate is
#: XLA's buffer plan of the one compiled program; around it the process holds
#: the whole batch's starts and results (NumPy and JAX copies), the compiled
#: executables and the allocator's rounding and fragmentation (an
#: accelerator's pool allocator), other processes share a CPU's memory and may
#: take more while the batch runs, and the line is extrapolated from batches
#: of 1 and 2 to thousands. Half of what is available leaves room for all of
#: that. Measured on a CPU (benchmarks/results/RESULTS.md, "Memory"): the
#: run's own resident peak was XLA's plan of outputs and temporaries to
#: within 2 MiB (238.1 against 236.1 MiB, 256 shells, float64), and compiling
#: took about 210 MiB more, which the estimate does not count.
MEMORY_FRACTION = 0.5

#: ``relax`` estimates only batches of more than this many members per call.
#: The estimate compiles two programs (20.7 s in float64 at N = 812 on the
#: shared 2-core CPU, "Memory" in benchmarks/results/RESULTS.md: longer than
#: compiling and running a small batch), while 64 members need 63 MiB at
#: N = 812 in float64 and 800 MiB at N = 10242, the finest mesh the
#: benchmarks run (13.1 MB per member): a small batch fits wherever the
#: package runs, and is never estimated.
ESTIMATE_MIN_BATCH = 64

#: The batch sizes compiled for the estimate's line (the smallest two: the
#: cheapest to compile; at N = 812 the line through them lies above XLA's plan
#: of every batch measured, 16 to 4096, by 1% to 5%: XLA's plan grows a little
#: less than linearly).
PROBE_SIZES = (1, 2)


@dataclasses.dataclass(frozen=True)
class MemoryEstimate:
    """Estimated peak bytes of a vmapped relaxation of B members:
    ``fixed + per_member * B``.

    Attributes:
      fixed: bytes independent of B (>= 0); per_member: bytes per member (> 0).
      probes: ``((b, bytes), ...)``, XLA's plan at each probed batch size.
      compile_s: seconds the probes took to lower and compile.
    """

    fixed: int
    per_member: int
    probes: tuple = ()
    compile_s: float = 0.0

    def peak(self, batch: int) -> int:
        """Estimated peak bytes of a batch of ``batch`` members."""
        return self.fixed + self.per_member * int(batch)

    def largest_batch(self, budget: float) -> int:
        """The largest power of two whose :meth:`peak` is within ``budget``
        bytes (0 when not even one member's is)."""
        if self.peak(1) > budget:
            return 0
        k = 1
        while self.peak(2 * k) <= budget:
            k *= 2
        return k


def _planned_bytes(compiled) -> int | None:
    """XLA's planned bytes of a compiled program (arguments + outputs +
    temporaries - aliased), or None where the backend has no analysis."""
    try:
        stats = compiled.memory_analysis()
    except NotImplementedError:
        return None
    if stats is None:
        return None
    try:
        return int(stats.argument_size_in_bytes + stats.output_size_in_bytes
                   + stats.temp_size_in_bytes - stats.alias_size_in_bytes)
    except AttributeError:
        return None


def fit_line(lower) -> MemoryEstimate | None:
    """The :class:`MemoryEstimate` through XLA's plans of ``lower(b).compile()``
    at b in :data:`PROBE_SIZES` (None where the backend has no analysis).

    The slope is at least the larger probe's bytes per member and the fixed
    part at least 0, so the line never lies below either probe."""
    import time

    t = time.perf_counter()
    probes = []
    for b in PROBE_SIZES:
        planned = _planned_bytes(lower(b).compile())
        if planned is None:
            return None
        probes.append((b, planned))
    (b1, m1), (b2, m2) = probes
    per = max(math.ceil((m2 - m1) / (b2 - b1)), math.ceil(m2 / b2), 1)
    fixed = max(m1 - per * b1, 0)
    return MemoryEstimate(fixed=int(fixed), per_member=int(per), probes=tuple(probes),
                          compile_s=time.perf_counter() - t)


def _read_int(path) -> int | None:
    try:
        with open(path) as f:
            text = f.read().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def _cgroup_room() -> int | None:
    """Room left under this process's cgroup memory limit (v2, then v1), or
    None where there is no limit."""
    for limit, usage in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                         ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
                          "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        cap, used = _read_int(limit), _read_int(usage)
        # v1 reports "no limit" as a huge number (2^63 rounded to pages).
        if cap is not None and used is not None and cap < 1 << 60:
            return max(cap - used, 0)
    return None


def _host_available() -> int:
    """Bytes of host memory available: MemAvailable, else free pages."""
    avail = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except OSError:
        pass
    if avail is None:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            avail = None
    room = _cgroup_room()
    if avail is None:
        return room if room is not None else 0
    return avail if room is None else min(avail, room)


def available_bytes(device=None) -> int:
    """Bytes a computation on ``device`` (default ``jax.local_devices()[0]``)
    can still take: ``bytes_limit - bytes_in_use`` of its allocator where it
    reports them (GPUs), else the host's available memory (a CPU)."""
    device = jax.local_devices()[0] if device is None else device
    try:
        stats = device.memory_stats()
    except (NotImplementedError, AttributeError, RuntimeError):
        stats = None
    if stats and "bytes_limit" in stats:
        return max(int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0)), 0)
    return _host_available()


def _mib(n) -> str:
    return f"{n / 2**20:.1f} MiB"


def chunk_size(size: int, estimate: MemoryEstimate | None, available: int | None,
               max_batch: int | None = None, fraction: float = MEMORY_FRACTION,
               what: str = "a relaxation") -> int:
    """Members per call for a batch of ``size``: at most ``max_batch``; the
    whole batch (or ``max_batch``) when ``estimate`` (None: unknown) says it
    takes at most ``fraction * available`` bytes, else the largest power of
    two that does. Raises MemoryError, with the estimate and what is
    available, when not even one member fits."""
    chunk = size if max_batch is None else min(size, max_batch)
    if estimate is None or available is None:
        return chunk
    budget = fraction * available
    if estimate.peak(chunk) <= budget:
        return chunk
    fits = estimate.largest_batch(budget)
    if fits == 0:
        raise MemoryError(
            f"{what} does not fit in memory even one member at a time: XLA estimates "
            f"{_mib(estimate.peak(1))} for one member ({_mib(estimate.per_member)} per "
            f"member + {_mib(estimate.fixed)} fixed; the batch of {size}: "
            f"{_mib(estimate.peak(size))}), and {_mib(available)} is available, of which "
            f"{fraction:g} ({_mib(budget)}) may be planned (MEMORY_FRACTION)")
    return min(chunk, fits)
