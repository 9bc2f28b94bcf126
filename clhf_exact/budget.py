"""The memory budget: how much memory an exact computation may take before it refuses.

Exact structures (the cost-augmented layered MDP, the occupancy LPs) can grow past the machine's memory. Rather
than let numpy or a solver die of an allocation failure minutes later, every large build estimates its size
*before* allocating and raises :class:`ValueError` naming the size, the budget and what to change.

The budget, in bytes, is resolved in this order:

1. an explicit ``memory_budget=`` argument of the call (an int number of bytes, or a string such as ``"2GB"``,
   ``"512MiB"``);
2. the environment variable ``CLHF_EXACT_MEMORY_BUDGET`` (same forms);
3. :data:`DEFAULT_FRACTION` of the memory available when the call starts (``MemAvailable`` of
   ``/proc/meminfo``, else physical memory).
"""

from __future__ import annotations

import os
import re

#: Fraction of the available memory an exact computation may use unless told otherwise.
DEFAULT_FRACTION = 0.5
#: Environment variable that overrides the default budget.
ENV_VAR = "CLHF_EXACT_MEMORY_BUDGET"

_UNITS = {"": 1, "B": 1, "KB": 10**3, "MB": 10**6, "GB": 10**9, "TB": 10**12,
          "KIB": 2**10, "MIB": 2**20, "GIB": 2**30, "TIB": 2**40}


def available_memory() -> int:
    """Bytes of memory available to a new allocation now (Linux ``MemAvailable``; elsewhere physical memory)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def parse_bytes(name: str, value) -> int:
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


def memory_budget(memory_budget=None) -> int:
    """The budget in bytes: the argument if given, else ``$CLHF_EXACT_MEMORY_BUDGET``, else the default fraction."""
    if memory_budget is not None:
        return parse_bytes("memory_budget", memory_budget)
    from_environment = os.environ.get(ENV_VAR)
    if from_environment:
        return parse_bytes(ENV_VAR, from_environment)
    return int(DEFAULT_FRACTION * available_memory())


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
        raise ValueError(
            f"memory_budget: {what} needs about {format_bytes(needed)}{held}, more than the memory budget of "
            f"{format_bytes(budget)}; {advice}, or raise the budget (memory_budget=... or ${ENV_VAR})"
        )
