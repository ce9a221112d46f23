"""`modarm library` (list the modules of a library) and `modarm library import` (convert a Timor
/ CoBRA modules.json into a library folder); `library_from_args` loads the library that the
global --library option names, for every command."""

from __future__ import annotations

import argparse

import numpy as np

from modarm_jax.host import format_table


def library_from_args(args: argparse.Namespace):
    """The library of --library (default: the bundled library/)."""
    from modarm_jax.library import default_library_path, load_library

    return load_library(getattr(args, "library", None) or default_library_path())


def format_library(lib) -> str:
    """One row per module: kind, end-effector, mass, joints, joint ranges, link length."""
    rows = [("module", "kind", "end-eff.", "mass [kg]", "joints", "range [deg]", "in->out [m]")]
    for m in lib.modules:
        rng = ", ".join(
            f"{np.degrees(lo):+.0f}..{np.degrees(hi):+.0f}" for lo, hi in m.joint_ranges
        )
        off = np.linalg.norm(m.T_seg_out[:3, 3]) if m.num_joints == 0 else None
        rows.append(
            (
                m.name,
                m.kind,
                "yes" if m.end_effector else "",
                f"{m.mass:.3f}",
                str(m.num_joints),
                rng or "-",
                f"{off:.3f}" if off is not None else "-",
            )
        )
    return format_table(rows) + f"\n{len(lib.modules)} modules in {lib.path}"


def cmd_library(args) -> int:
    """`modarm library`: print the module table."""
    print(format_library(library_from_args(args)))
    return 0


def add_import_parser(subparsers) -> argparse.ArgumentParser:
    """Add the `import` sub-command (for `modarm library import`) to an argparse subparsers
    object; it sets func=cmd_import."""
    s = subparsers.add_parser(
        "import", help="convert a Timor / CoBRA modules.json into a module library folder"
    )
    s.add_argument("modules_json", help="Timor modules.json")
    s.add_argument("--out", required=True, help="library folder to write")
    s.add_argument(
        "--skip-unsupported",
        action="store_true",
        help="import the representable modules and list the others (default: refuse)",
    )
    s.add_argument(
        "--force", action="store_true", help="replace the *.urdf and library.json already in OUT"
    )
    s.set_defaults(func=cmd_import)
    return s


def cmd_import(args) -> int:
    """Run the import and print what was imported and what was skipped (and why)."""
    from modarm_jax.library import import_timor

    report = import_timor(
        args.modules_json,
        args.out,
        skip_unsupported=args.skip_unsupported,
        overwrite=getattr(args, "force", False),
    )
    print(report.format())
    return 0


def add_parsers(subparsers) -> None:
    """Register `library` and its `import` sub-command."""
    s = subparsers.add_parser("library", help="list the modules of a library (or import one)")
    s.set_defaults(func=cmd_library)
    add_import_parser(s.add_subparsers(dest="library_command"))
