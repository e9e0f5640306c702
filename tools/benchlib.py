"""Helpers shared by the benchmark scripts in this folder (run them as ``python tools/X.py``)."""

from __future__ import annotations

import argparse
import math
import os
import platform
from collections.abc import Callable
from pathlib import Path

__all__ = ["two_cpus", "machine_line", "positive", "sizes_type", "service_env"]


def service_env() -> dict[str, str]:
    """The environment of a child measured as ``offboard fly`` runs: one BLAS thread
    (offboard/cli.py sets the same before numpy loads)."""
    env = dict(os.environ)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    return env


def two_cpus() -> tuple[int | None, int | None]:
    """The measured process's CPU and the helper process's CPU (the same on a 1-CPU box)."""
    try:
        allowed = sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return None, None
    return allowed[0], allowed[1] if len(allowed) > 1 else allowed[0]


def machine_line(modules: tuple[str, ...]) -> str:
    """One line naming the machine and the versions of ``modules``."""
    model = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = os.cpu_count() or 0
    versions = [f"Python {platform.python_version()}"]
    for mod in modules:
        try:
            m = __import__(mod)
            versions.append(f"{mod} {getattr(m, '__version__', '?')}")
        except ImportError:
            pass
    return (f"Machine: nproc {affinity} (cpu_count {os.cpu_count()}), {model}, "
            f"{', '.join(versions)}, {platform.system()} {platform.release()}")


def positive(text: str) -> float:
    v = float(text)
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return v


def sizes_type(minimum: int, example: str) -> Callable[[str], list[int]]:
    """An argparse type for a comma-separated list of vehicle counts >= ``minimum``."""
    def parse(text: str) -> list[int]:
        try:
            sizes = [int(s) for s in text.split(",") if s.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected e.g. {example}, got {text!r}") from None
        if not sizes or min(sizes) < minimum:
            raise argparse.ArgumentTypeError(f"sizes must be >= {minimum}, got {text!r}")
        return sizes
    return parse
