"""Import a Timor / CoBRA module library (`modules.json`) as a modarm_jax module library folder.

`import_timor(modules_json, out_dir)` writes one URDF per module in our interface convention
(library/README.md) plus a `library.json` with `max_joints_per_module` and the connector rules,
and returns an ImportReport (`modarm library import modules.json --out DIR [--skip-unsupported]`
on the command line). The format as followed here is described in timor_parse, the mapping in
timor_convert.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from modarm_jax.errors import LibraryError
from modarm_jax.host import read_json
from modarm_jax.library.loader import Library, load_library
from modarm_jax.library.timor_convert import _convert, _Plan, _snake, _unique
from modarm_jax.library.timor_parse import _Unsupported

__all__ = ["ImportedModule", "SkippedModule", "ImportReport", "import_timor"]


@dataclass(frozen=True)
class ImportedModule:
    """A converted module: our file name (name), the Timor header ID and name, our kind
    ("base" | "active" | "passive"), joints on the input->output path, mass [kg], notes."""

    name: str
    timor_id: str
    timor_name: str
    kind: str
    end_effector: bool
    num_joints: int
    mass: float
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class SkippedModule:
    """A module that cannot be represented, with the reason."""

    timor_id: str
    timor_name: str
    reason: str


@dataclass
class ImportReport:
    """What `import_timor` wrote (out_dir, one URDF per imported module, library.json) and what
    it skipped; library is the written folder loaded with load_library."""

    source: Path
    out_dir: Path
    imported: list[ImportedModule] = field(default_factory=list)
    skipped: list[SkippedModule] = field(default_factory=list)
    max_joints_per_module: int = 1
    library: Library | None = None

    def by_timor_id(self, timor_id: str) -> ImportedModule:
        return next(m for m in self.imported if m.timor_id == str(timor_id))

    def format(self) -> str:
        from modarm_jax.host import format_table

        rows = [("module", "Timor ID", "Timor name", "kind", "joints", "mass [kg]")]
        for m in self.imported:
            kind = m.kind + (", end-effector" if m.end_effector else "")
            rows.append(
                (m.name, m.timor_id, m.timor_name, kind, str(m.num_joints), f"{m.mass:.4g}")
            )
        out = [
            f"imported {len(self.imported)} modules from {self.source} into {self.out_dir} "
            f"(max_joints_per_module {self.max_joints_per_module}):",
            format_table(rows),
        ]
        notes = [f"  {m.name}: {n}" for m in self.imported for n in m.notes]
        if notes:
            out += ["notes:", *notes]
        if self.skipped:
            out.append(f"skipped {len(self.skipped)} unsupported modules:")
            out += [f"  {s.timor_name!r} (ID {s.timor_id}): {s.reason}" for s in self.skipped]
        else:
            out.append("skipped: none")
        return "\n".join(out)

    def __str__(self) -> str:
        return self.format()


def _read_modules(path: Path) -> list[dict]:
    data = read_json(path, LibraryError)
    mods = data.get("modules") if isinstance(data, dict) else data
    if not isinstance(mods, list) or not all(isinstance(m, dict) for m in mods):
        raise LibraryError(
            f'{path}: expected a list of modules or an object with a "modules" list (Timor '
            "modules.json)"
        )
    return mods


def import_timor(
    modules_json: str | Path,
    out_dir: str | Path,
    skip_unsupported: bool = False,
    max_joints: int = 2,
    overwrite: bool = False,
) -> ImportReport:
    """Convert every module of a Timor `modules.json` into `<out_dir>/<name>.urdf` and write
    `<out_dir>/library.json` (max_joints_per_module, connector rules, provenance).

    Modules that cannot be represented (prismatic or passive joints, not exactly two
    connectors, branching revolute joints, missing limits, more than `max_joints` revolute
    joints between the connectors, ...) raise a LibraryError naming each such module (name,
    ID, reason) before anything is written, unless skip_unsupported: then they are listed in
    report.skipped. Names: the Timor name in snake_case (the ID appended on a clash).
    overwrite: remove the *.urdf and library.json already in out_dir (else such a folder is
    refused). The written folder is loaded with load_library (report.library)."""
    src = Path(modules_json)
    out = Path(out_dir)
    plans, skipped = _plan_modules(_read_modules(src), src.parent, max_joints)
    _check_importable(src, plans, skipped, skip_unsupported)
    existing = _existing_library(out, overwrite)
    out.mkdir(parents=True, exist_ok=True)
    for f in existing:
        f.unlink()
    njoints = max([1] + [p.num_joints for _, p in plans])
    manifest = _manifest(src, plans, skipped, njoints)
    for name, p in plans:
        (out / f"{name}.urdf").write_text(p.urdf)
    (out / "library.json").write_text(json.dumps(manifest, indent=2) + "\n")
    lib = load_library(out)
    imported = [
        ImportedModule(
            name=name,
            timor_id=p.timor_id,
            timor_name=p.timor_name,
            kind=lib[name].kind,
            end_effector=lib[name].end_effector,
            num_joints=lib[name].num_joints,
            mass=lib[name].mass,
            notes=tuple(p.notes),
        )
        for name, p in plans
    ]
    return ImportReport(src, out, imported, skipped, njoints, lib)


def _plan_modules(
    mods: list[dict], base_dir: Path, max_joints: int
) -> tuple[list[tuple[str, _Plan]], list[SkippedModule]]:
    """Convert each module under a unique name: (name, plan) of the representable ones and the
    skipped ones with their reasons."""
    plans: list[tuple[str, _Plan]] = []
    skipped: list[SkippedModule] = []
    taken: set[str] = set()
    seen_ids: set[str] = set()
    for k, mod in enumerate(mods):
        header = mod.get("header") if isinstance(mod, dict) else None
        if not isinstance(header, dict):
            what = "module" if not isinstance(mod, dict) else "header"
            reason = f"the {what} must be a JSON object, got {type(header or mod).__name__}"
            skipped.append(SkippedModule(f"#{k}", f"#{k}", reason))
            continue
        tid = str(header.get("ID", f"#{k}"))
        tname = str(header.get("name", tid))
        if tid in seen_ids:
            skipped.append(SkippedModule(tid, tname, "module ID used twice"))
            continue
        seen_ids.add(tid)
        base = _snake(tname)
        name = _unique(base if base not in taken else _snake(f"{tname} {tid}"), taken)
        try:
            plans.append((name, _convert(mod, name, base_dir, max_joints)))
        except _Unsupported as e:
            taken.discard(name)
            skipped.append(SkippedModule(tid, tname, str(e)))
        except (TypeError, ValueError, AttributeError, KeyError, IndexError) as e:
            taken.discard(name)  # a field of the wrong type or shape
            reason = f"malformed module entry ({type(e).__name__}: {e})"
            skipped.append(SkippedModule(tid, tname, reason))
    return plans, skipped


def _check_importable(
    src: Path, plans: list[tuple[str, _Plan]], skipped: list[SkippedModule], skip_unsupported
) -> None:
    """Refuse unsupported modules (unless skip_unsupported) and a library without a base or
    without an end-effector."""
    if skipped and not skip_unsupported:
        lines = "; ".join(f"{s.timor_name!r} (ID {s.timor_id}): {s.reason}" for s in skipped)
        raise LibraryError(
            f"{src}: {len(skipped)} modules cannot be represented: {lines} "
            "(skip_unsupported=True / --skip-unsupported imports the others)"
        )
    if not any(p.is_base for _, p in plans):
        raise LibraryError(f"{src}: no importable base module (a connector of type 'base')")
    if not any(p.is_eef for _, p in plans):
        raise LibraryError(f"{src}: no importable end-effector (a connector of type 'eef')")


def _existing_library(out: Path, overwrite: bool) -> list[Path]:
    """The *.urdf and library.json already in out (to remove); refused unless overwrite."""
    existing = sorted(out.glob("*.urdf")) + (
        [out / "library.json"] * (out / "library.json").exists()
    )
    if existing and not overwrite:
        raise LibraryError(
            f"{out}: already holds a library ({existing[0].name}, ...); choose an empty folder "
            "or pass overwrite=True (--force) to replace its *.urdf and library.json"
        )
    return existing


def _manifest(
    src: Path, plans: list[tuple[str, _Plan]], skipped: list[SkippedModule], njoints: int
) -> dict:
    """library.json: max_joints_per_module, the connector rules and the provenance."""
    return {
        "max_joints_per_module": njoints,
        "connectors": {
            name: {side: c.to_json() for side, c in p.rules.items()} for name, p in plans
        },
        "imported_from": {
            "format": "Timor modules.json",
            "file": str(src),
            "modules": {name: {"ID": p.timor_id, "name": p.timor_name} for name, p in plans},
            "skipped": [
                {"ID": s.timor_id, "name": s.timor_name, "reason": s.reason} for s in skipped
            ],
        },
    }
