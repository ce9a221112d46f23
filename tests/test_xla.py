"""modarm_jax._xla: the XLA_FLAGS settings applied at import."""

from __future__ import annotations

from modarm_jax import _xla


def test_xla_flags_merged_and_user_flags_win():
    opt = _xla.XLA_LLVM_OPTIONS[0]
    assert _xla.merged_xla_flags("", False) == f"--xla_backend_extra_options={opt}"
    got = _xla.merged_xla_flags("--xla_backend_extra_options=-foo=1 --bar", True).split()
    assert got == [
        f"--xla_backend_extra_options=-foo=1,{opt}",
        "--bar",
        "--xla_cpu_prefer_vector_width=512",
    ]
    user = f"--xla_backend_extra_options={opt.split('=')[0]}=7 --xla_cpu_prefer_vector_width=256"
    assert _xla.merged_xla_flags(user, True) == user
    import os

    if os.environ.get("MODARM_NO_XLA_FLAGS", "") in ("", "0"):  # set on import of modarm_jax
        assert opt in os.environ.get("XLA_FLAGS", "")
