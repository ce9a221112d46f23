"""Shared helpers of the benchmark scripts (machine description)."""

from __future__ import annotations

import os
import platform
from pathlib import Path

import jax


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (platform.processor() elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def machine() -> dict:
    """CPU model, core count and jax version, for the results files."""
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "jax": jax.__version__}
