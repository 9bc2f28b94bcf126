"""Running a refusal case in a child process (whose address space the script caps) and reading its report."""

from __future__ import annotations

import subprocess
import sys
import time


def run_refusal(script: str) -> tuple[float, str, float]:
    """Run ``script``, which prints ``REFUSED <seconds> <message>`` when the call refuses with a ValueError; the
    seconds it took to refuse, the message and the child's wall time. Fails the test on any other outcome."""
    start = time.perf_counter()
    finished = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    elapsed = time.perf_counter() - start
    assert finished.returncode == 0, finished.stderr[-2000:]
    assert finished.stdout.startswith("REFUSED"), finished.stdout + finished.stderr[-2000:]
    seconds, message = finished.stdout.split(" ", 2)[1:]
    return float(seconds), message, elapsed
