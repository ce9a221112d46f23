"""`modarm warmup`: compile the standard programs into the persistent compilation cache, so
that later processes (an image, a CI job, every node of a cluster) load instead of compiling."""

from __future__ import annotations

from modarm_jax.cli.library_cmds import library_from_args
from modarm_jax.errors import ModarmError


def cmd_warmup(args) -> int:
    """`modarm warmup`: run warm_up on the library and print what it compiled and the cache."""
    import jax

    from modarm_jax.compile_cache import warm_up

    if not jax.config.jax_compilation_cache_dir:
        raise ModarmError(
            "warmup: the persistent compilation cache is off (MODARM_CACHE_DIR=off); set "
            "MODARM_CACHE_DIR to a folder or unset it"
        )
    lib = library_from_args(args)
    print(f"compiling the standard programs of {lib.path} into "
          f"{jax.config.jax_compilation_cache_dir}", flush=True)  # fmt: skip
    info = warm_up(lib, progress=True)
    total = sum(s["programs"] for s in info["steps"])
    print(f"{total} programs in {info['seconds']:.1f} s; the cache holds {info['cache_files']} "
          f"files, {info['cache_bytes'] / 2**20:.1f} MiB")  # fmt: skip
    return 0


def add_parsers(subparsers) -> None:
    """Register `warmup`."""
    s = subparsers.add_parser(
        "warmup",
        help="compile the standard programs into the persistent compilation cache",
        description="Compile the programs a `modarm search` (ga, and ddqn when the library "
        "ships networks/ddqn_per) and a `modarm check` compile for up to 8 tasks with up to 8 "
        "obstacle boxes, on designs of up to 8 and of 9-15 joints and each collision-sphere "
        "bucket the library's designs reach, into the persistent "
        "compilation cache ($MODARM_CACHE_DIR, default ~/.cache/modarm_jax/xla), so that "
        "later runs skip their compile time.",
    )
    s.set_defaults(func=cmd_warmup)
