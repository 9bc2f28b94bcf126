"""The memory budget: how much memory an exact computation may take before it refuses.

Exact structures (the cost-augmented layered MDP, the occupancy LPs) can grow past the machine's memory. Rather
than let numpy or a solver die of an allocation failure minutes later, every large build estimates its size
*before* allocating and raises :class:`ValueError` naming the size, the budget and what to change.

The budget, in bytes, is resolved in this order:

1. an explicit ``memory_budget=`` argument of the call (an int number of bytes, or a string such as ``"2GB"``,
   ``"512MiB"``);
2. the environment variable ``CLHF_EXACT_MEMORY_BUDGET`` (same forms);
3. the smallest of :data:`DEFAULT_FRACTION` of the memory available when the call starts (``MemAvailable`` of
   ``/proc/meminfo``, else physical memory), the room left under the process's address-space limit
   (``RLIMIT_AS`` minus the address space already mapped, ``VmSize``) and the room left in its cgroup
   (``memory.max`` minus the cgroup's usage, reclaimable page cache not counted).

A budget given explicitly (1 or 2) is still capped by the two hard limits of 3 — past them an allocation fails with
``MemoryError`` (or the kernel's OOM killer) whatever the budget says — times :data:`HARD_LIMIT_FRACTION` (room for
the interpreter's own allocations and fragmentation). :func:`budget_source` says which limit decided.
"""

from __future__ import annotations

import os
import re
import resource
import sys
from typing import TypeAlias

#: Fraction of the available memory an exact computation may use unless told otherwise.
DEFAULT_FRACTION = 0.5
#: Environment variable that overrides the default budget.
ENV_VAR = "CLHF_EXACT_MEMORY_BUDGET"
#: A memory budget as the exact functions take it (``memory_budget=``): an int number of bytes, a string such as
#: ``"2GB"`` or ``"512MiB"``, or None for the default of :func:`memory_budget`.
MemoryBudget: TypeAlias = "int | str | None"
#: Fraction of the room under a hard limit (``RLIMIT_AS``, cgroup ``memory.max``) a computation may plan to use:
#: the rest absorbs what no estimate counts (allocator fragmentation, temporaries of numpy and scipy).
HARD_LIMIT_FRACTION = 0.8
#: Where the cgroup (v2, else v1) files of this process are looked for.
CGROUP_ROOT = "/sys/fs/cgroup"

_UNITS = {
    "": 1,
    "B": 1,
    "KB": 10**3,
    "MB": 10**6,
    "GB": 10**9,
    "TB": 10**12,
    "KIB": 2**10,
    "MIB": 2**20,
    "GIB": 2**30,
    "TIB": 2**40,
}


def _kib_field(path: str, key: str) -> int | None:
    """The ``key:`` line of a ``/proc`` file in kB, as bytes (``None`` without the file or the line)."""
    try:
        with open(path, encoding="ascii") as lines:
            for line in lines:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def available_memory() -> int:
    """Bytes of memory available to a new allocation now (Linux ``MemAvailable``; elsewhere physical memory)."""
    available = _kib_field("/proc/meminfo", "MemAvailable")
    return available if available is not None else os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def _read_int(path: str) -> int | None:
    try:
        with open(path, encoding="ascii") as handle:
            text = handle.read().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def _mapped_bytes() -> int:
    """The address space this process has mapped now (``VmSize`` of ``/proc/self/status``; 0 if unknown)."""
    return _kib_field("/proc/self/status", "VmSize") or 0


def peak_rss() -> int:
    """This process's peak resident set in bytes: ``VmHWM`` of ``/proc/self/status`` where there is one, else
    ``ru_maxrss``. On Linux ``ru_maxrss`` of a process started by fork and exec begins at its parent's peak, so a
    child of a large parent reports the parent's memory; ``VmHWM`` counts the process's own address space only."""
    peak = _kib_field("/proc/self/status", "VmHWM")
    if peak is not None:
        return peak
    scale = 1 if sys.platform == "darwin" else 1024  # bytes on macOS, KiB elsewhere
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * scale


def address_space_room() -> int | None:
    """Bytes still mappable under the soft ``RLIMIT_AS`` (limit minus ``VmSize``), or None if unlimited."""
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft == resource.RLIM_INFINITY:
        return None
    return max(0, soft - _mapped_bytes())


def _cgroup_directory() -> tuple[str, str] | None:
    """(directory, version) of this process's memory cgroup, or None."""
    try:
        with open("/proc/self/cgroup", encoding="ascii") as handle:
            lines = handle.read().splitlines()
    except OSError:
        return None
    for line in lines:
        parts = line.split(":", 2)
        if len(parts) == 3 and parts[0] == "0" and parts[1] == "":
            directory = os.path.join(CGROUP_ROOT, parts[2].lstrip("/"))
            if os.path.exists(os.path.join(directory, "memory.max")):
                return directory, "v2"
            if os.path.exists(os.path.join(CGROUP_ROOT, "memory.max")):
                return CGROUP_ROOT, "v2"
        if len(parts) == 3 and "memory" in parts[1].split(","):
            for directory in (
                os.path.join(CGROUP_ROOT, "memory", parts[2].lstrip("/")),
                os.path.join(CGROUP_ROOT, "memory"),
            ):
                if os.path.exists(os.path.join(directory, "memory.limit_in_bytes")):
                    return directory, "v1"
    return None


def cgroup_room() -> int | None:
    """Bytes left in this process's memory cgroup (``memory.max`` minus usage, inactive page cache not counted), or
    None without a limit."""
    found = _cgroup_directory()
    if found is None:
        return None
    directory, version = found
    limit_file, usage_file = (
        ("memory.max", "memory.current") if version == "v2" else ("memory.limit_in_bytes", "memory.usage_in_bytes")
    )
    limit = _read_int(os.path.join(directory, limit_file))
    if limit is None or limit >= 1 << 60:  # "max", or v1's "no limit" (a huge page-aligned number)
        return None
    usage = _read_int(os.path.join(directory, usage_file)) or 0
    reclaimable = 0
    try:
        with open(os.path.join(directory, "memory.stat"), encoding="ascii") as stat:
            for line in stat:
                key, _, value = line.partition(" ")
                if key in ("inactive_file", "total_inactive_file"):
                    reclaimable = max(reclaimable, int(value))
    except (OSError, ValueError):
        pass
    return max(0, limit - max(0, usage - reclaimable))


def _hard_limits() -> list[tuple[int, str]]:
    limits = []
    for room, name in (
        (address_space_room(), "the address-space limit RLIMIT_AS"),
        (cgroup_room(), "the cgroup's memory.max"),
    ):
        if room is not None:
            limits.append((int(HARD_LIMIT_FRACTION * room), name))
    return limits


def parse_bytes(name: str, value: object) -> int:
    """Read a size given as a positive int of bytes or a string like ``"2GB"``/``"512MiB"``; errors name ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, str)):
        raise ValueError(f"{name}: expected a positive number of bytes (int) or a string like '2GB', got {value!r}")
    if isinstance(value, int):
        size = value
    else:
        match = re.fullmatch(r"\s*([0-9]+(?:\.[0-9]+)?)\s*([KMGT]?I?B?)\s*", value.upper())
        if match is None or match.group(2) not in _UNITS:
            raise ValueError(f"{name}: expected a size like '2GB', '512MiB' or '1000000', got {value!r}")
        size = int(float(match.group(1)) * _UNITS[match.group(2)])
    if size <= 0:
        raise ValueError(f"{name}: expected a positive size, got {value!r}")
    return size


def budget_source(memory_budget: MemoryBudget = None) -> tuple[int, str]:
    """``(bytes, what decided it)``: the budget of :func:`memory_budget` and the name of the limit that set it."""
    if memory_budget is not None:
        candidates = [(parse_bytes("memory_budget", memory_budget), "memory_budget=")]
    elif os.environ.get(ENV_VAR):
        candidates = [(parse_bytes(ENV_VAR, os.environ[ENV_VAR]), f"${ENV_VAR}")]
    else:
        candidates = [(int(DEFAULT_FRACTION * available_memory()), "half the available memory")]
    return min(candidates + _hard_limits())


def memory_budget(memory_budget: MemoryBudget = None) -> int:
    """The budget in bytes (module docstring): the argument if given, else ``$CLHF_EXACT_MEMORY_BUDGET``, else half
    the available memory; each capped by the room under ``RLIMIT_AS`` and the cgroup's ``memory.max``."""
    return budget_source(memory_budget)[0]


def format_bytes(size: float) -> str:
    """``1.23 GiB``-style text for messages."""
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if abs(size) >= scale:
            return f"{size / scale:.2f} {unit}"
    return f"{int(size)} B"


def check_within_budget(what: str, needed: float, budget: int, *, in_use: float = 0, advice: str) -> None:
    """Raise :class:`ValueError` if ``in_use + needed`` bytes exceed ``budget``.

    Args:
        what: the structure being built, e.g. ``"layer 17 of the layered MDP (3,000,000 candidate nodes)"``.
        needed: the estimated bytes of the next allocation.
        budget: the budget in bytes (from :func:`memory_budget`).
        in_use: bytes the computation holds already.
        advice: what the user can change, e.g. ``"coarsen the costs (Costs(..., denominator=D))"``.
    """
    if in_use + needed > budget:
        held = f" on top of {format_bytes(in_use)} already held" if in_use else ""
        capped = [name for room, name in _hard_limits() if room <= budget]
        raise_it = (
            f"or raise {capped[0]} (the budget is capped by it)"
            if capped
            else f"or raise the budget (memory_budget=... or ${ENV_VAR})"
        )
        raise ValueError(
            f"memory_budget: {what} needs about {format_bytes(needed)}{held}, more than the memory budget of "
            f"{format_bytes(budget)}; {advice}, {raise_it}"
        )
