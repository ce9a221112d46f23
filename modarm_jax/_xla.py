"""XLA:CPU settings for the IK kernel, applied to XLA_FLAGS when modarm_jax is imported."""

from __future__ import annotations

import os
import sys
import warnings

__all__ = ["configure_xla", "merged_xla_flags", "XLA_LLVM_OPTIONS"]

# XLA:CPU settings for the IK kernel, measured on this project's 2-core AVX-512 Xeon (15 slots):
# - LLVM's loop vectorizer: when every lane has its own chain (the env, search over many designs,
#   multi-design evaluate) the fused DLS loop reads ~260 per-lane arrays, more runtime alias
#   checks than LLVM's default limit (128), so it left the whole loop scalar ("too many memory
#   checks needed"): 2.0 M -> 8.7 M DLS iterations/s (B = 2048). The checks run once per call.
# - 512-bit vectors where the CPU has AVX-512 (XLA prefers 256): shared chain 14-16 M -> 21-23 M
#   DLS iterations/s (B = 4096-16384), per-lane chains 8.7 M -> 11 M.
# Both change only the machine code, not the arithmetic (elementwise IEEE float32 ops).
XLA_LLVM_OPTIONS = ("-vectorize-memory-check-threshold=100000",)


def _has_avx512() -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            return " avx512f" in f.read()
    except OSError:
        return False


def merged_xla_flags(flags: str, avx512: bool) -> str:
    """XLA_FLAGS `flags` with the settings above added; flags the user already set win."""
    parts = flags.split()
    missing = [o for o in XLA_LLVM_OPTIONS if o.split("=")[0] not in flags]
    if missing:
        key = "--xla_backend_extra_options="
        for i, part in enumerate(parts):
            if part.startswith(key):
                parts[i] = part + "," + ",".join(missing)
                break
        else:
            parts.append(key + ",".join(missing))
    if avx512 and "xla_cpu_prefer_vector_width" not in flags:
        parts.append("--xla_cpu_prefer_vector_width=512")
    return " ".join(parts)


def configure_xla() -> bool:
    """Set XLA_FLAGS to merged_xla_flags(XLA_FLAGS, CPU has AVX-512).

    Must run before JAX creates its CPU backend (modarm_jax's __init__ calls it first thing);
    returns False, with a warning, when a backend already exists (results are unchanged, only
    the IK is slower). MODARM_NO_XLA_FLAGS=1 turns it off.
    """
    if os.environ.get("MODARM_NO_XLA_FLAGS", "") not in ("", "0"):
        return False
    flags = os.environ.get("XLA_FLAGS", "")
    new = merged_xla_flags(flags, _has_avx512())
    if new == flags:
        return True
    # a backend can only exist once JAX is imported (xla_bridge: a private module, used only to
    # detect a live backend)
    xla_bridge = sys.modules.get("jax._src.xla_bridge")
    if xla_bridge is not None and getattr(xla_bridge, "_backends", None):
        warnings.warn(
            "modarm_jax was imported after JAX created its backend, so its XLA settings "
            "(modarm_jax/_xla.py) are not applied; the IK may run 1.5-4x slower. Import "
            "modarm_jax before running JAX code.",
            stacklevel=3,
        )
        return False
    os.environ["XLA_FLAGS"] = new
    return True
