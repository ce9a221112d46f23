"""Host-side utilities shared by the loaders, the CLI and the run writers: reading a user's
JSON, atomic file writes, the entries of the on-disk caches, JSON conversion, integer argument
checks and text tables."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import pickle
import stat
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from modarm_jax.errors import ModarmError

__all__ = [
    "tree_take",
    "to_device",
    "read_json",
    "atomic_write",
    "files_hash",
    "read_pickle",
    "write_pickle",
    "to_jsonable",
    "check_int",
    "check_number",
    "check_numbers",
    "check_instance",
    "as_path",
    "make_output_dir",
    "check_output_file",
    "check_memory",
    "format_table",
    "pow2_at_least",
]


def pow2_at_least(n: int, floor: int = 1) -> int:
    """The smallest power of two >= n (n < 1 counts as 1), at least `floor`: the batch buckets
    that keep compiled shapes few."""
    return max(floor, 1 << (max(int(n), 1) - 1).bit_length())


def to_device(x: Any, dtype: Any = None) -> Any:
    """An array-like as a device array of dtype, by transfer: unlike jnp.asarray outside jit,
    which runs (and so compiles) a small program per shape and dtype."""
    import jax

    return jax.device_put(np.asarray(x, dtype))


MAX_INPUT_BYTES = 256 << 20  # the largest input file (task, design, library, grid) read


def read_input_bytes(path: str | Path, error: type[ModarmError], prefix: str = "") -> bytes:
    """The bytes of a user's input file; `error` naming it when it is missing, a directory, not
    a regular file (a FIFO or a device would block or never end), larger than
    MAX_INPUT_BYTES, or unreadable."""
    path = as_path(f"{prefix}path" if not prefix else prefix.rstrip(": "), path, error)
    try:
        st = path.stat()
    except OSError as e:
        raise error(f"{prefix}{path}: cannot read ({e})") from None
    if stat.S_ISDIR(st.st_mode):
        raise error(f"{prefix}{path}: is a directory, not a file")
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{prefix}{path}: not a regular file")
    if st.st_size > MAX_INPUT_BYTES:
        raise error(f"{prefix}{path}: {st.st_size} bytes, more than {MAX_INPUT_BYTES} allowed")
    try:
        return path.read_bytes()
    except OSError as e:
        raise error(f"{prefix}{path}: cannot read ({e})") from None


def read_input_text(path: str | Path, error: type[ModarmError], prefix: str = "") -> str:
    """read_input_bytes decoded as UTF-8 (a BOM is dropped); `error` naming the file and the
    first byte that is not UTF-8."""
    data = read_input_bytes(path, error, prefix)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise error(
            f"{prefix}{path}: not UTF-8 text (byte 0x{data[e.start]:02x} at offset {e.start})"
        ) from None


def read_json(path: str | Path, error: type[ModarmError], prefix: str = "") -> Any:
    """Parse a user's JSON file (read_input_text); broken JSON raises `error` naming it."""
    text = read_input_text(path, error, prefix)
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise error(f"{prefix}{path}: broken JSON ({e})") from None


def atomic_write(path: Path, data: bytes) -> None:
    """Write `data` to a temporary file beside `path`, fsync it and rename it over `path`, so
    that a reader (or a resumed run after a kill) sees the old file or the new one, never half."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def files_hash(root: Path, paths: Iterable[Path], *extra: str) -> str:
    """A hex key of the files' names (relative to root) and bytes, in order, and of the extra
    strings: the cache entries made from source code go stale when any of them changes."""
    h = hashlib.sha256("|".join(extra).encode())
    for path in paths:
        h.update(str(Path(path).relative_to(root)).encode() + b"\0" + Path(path).read_bytes())
    return h.hexdigest()


def read_pickle(entry: Path | None, kind: type) -> Any:
    """The object of type `kind` pickled in a cache entry; None when there is no entry (or no
    cache: entry None) or it is torn or foreign."""
    if entry is None:
        return None
    try:
        obj = pickle.loads(entry.read_bytes())
    except Exception:  # missing, torn or foreign
        return None
    return obj if isinstance(obj, kind) else None


def write_pickle(entry: Path | None, obj: Any) -> None:
    """Pickle obj into a cache entry (atomically); silently nothing without a cache (entry None)
    or when the folder cannot be written."""
    if entry is None:
        return
    try:
        entry.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(entry, pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))
    except OSError:
        pass


def to_jsonable(x: Any, nonfinite_as_none: bool = False) -> Any:
    """Dataclasses, dicts, tuples, lists, numpy / JAX arrays and numpy scalars as plain JSON
    values (dict keys as strings); with nonfinite_as_none, inf and NaN floats become None."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {
            f.name: to_jsonable(getattr(x, f.name), nonfinite_as_none)
            for f in dataclasses.fields(x)
        }
    if isinstance(x, dict):
        return {str(k): to_jsonable(v, nonfinite_as_none) for k, v in x.items()}
    if isinstance(x, tuple | list):
        return [to_jsonable(v, nonfinite_as_none) for v in x]
    if hasattr(x, "__array__") and not isinstance(x, np.generic):
        return to_jsonable(np.asarray(x).tolist(), nonfinite_as_none)
    if isinstance(x, np.generic):
        x = x.item()
    if nonfinite_as_none and isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def tree_take(tree, idx):
    """Every leaf of a pytree indexed by idx on its leading axis (numpy or JAX arrays)."""
    import jax

    return jax.tree.map(lambda x: x[idx], tree)


def check_int(
    field: str, value, lo: int, hi: int | None = None, error: type[ModarmError] = ModarmError
) -> int:
    """`value` as an int when it is an integer (not a bool) in lo..hi, else `error` naming
    `field` and the value."""
    if (
        isinstance(value, bool)
        or not isinstance(value, int | np.integer)
        or value < lo
        or (hi is not None and value > hi)
    ):
        rng = f">= {lo}" if hi is None else f"in {lo}..{hi}"
        raise error(f"{field}: must be an integer {rng}, got {value!r}")
    return int(value)


def _range_text(lo: float | None, hi: float | None, lo_open: bool) -> str:
    """ " in [lo, hi]", " > lo", " <= hi" ... (empty without bounds)."""
    if lo is not None and hi is not None:
        return f" in {'(' if lo_open else '['}{lo}, {hi}]"
    if lo is not None:
        return f" {'>' if lo_open else '>='} {lo}"
    return f" <= {hi}" if hi is not None else ""


def _in_range(x, lo: float | None, hi: float | None, lo_open: bool):
    """Whether x (a number or an array) lies in the range, elementwise."""
    ok = np.ones(np.shape(x), bool)
    if lo is not None:
        ok &= (x > lo) if lo_open else (x >= lo)
    if hi is not None:
        ok &= x <= hi
    return ok


def check_number(
    field: str,
    value,
    lo: float | None = None,
    hi: float | None = None,
    error: type[ModarmError] = ModarmError,
    lo_open: bool = False,
) -> float:
    """`value` as a float when it is a finite real number (not a bool, not text) in [lo, hi]
    ((lo, hi] with lo_open), else `error` naming `field` and the value."""
    ok = not isinstance(value, bool) and isinstance(value, int | float | np.integer | np.floating)
    ok = ok and bool(np.isfinite(value)) and bool(_in_range(value, lo, hi, lo_open))
    if not ok:
        raise error(
            f"{field}: must be a finite number{_range_text(lo, hi, lo_open)}, got {value!r}"
        )
    return float(value)


def _holds_bool(value) -> bool:
    """Whether a (nested) list, tuple or array holds a boolean where a number belongs."""
    if isinstance(value, bool | np.bool_):
        return True
    if isinstance(value, np.ndarray):
        return value.dtype == bool
    return isinstance(value, list | tuple) and any(_holds_bool(v) for v in value)


def check_numbers(
    field: str,
    value,
    lo: float | None = None,
    hi: float | None = None,
    error: type[ModarmError] = ModarmError,
    lo_open: bool = False,
) -> np.ndarray:
    """`value` (a number, a nested list or an array) as a float64 array when it holds finite
    real numbers only (no booleans, text or ragged lists), each in the range of check_number;
    else `error` naming `field`, the first bad entry's index and the value."""
    if _holds_bool(value):
        raise error(f"{field}: expected numbers, got a boolean in {value!r}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise error(f"{field}: expected numbers (a regular array), got {value!r}") from None
    if not np.all(np.isfinite(arr)):
        raise error(f"{field}: NaN or infinite value in {arr.tolist()}")
    ok = _in_range(arr, lo, hi, lo_open)
    if not np.all(ok):
        idx = tuple(int(i) for i in np.argwhere(~ok)[0]) if arr.ndim else ()
        where = "".join(f"[{i}]" for i in idx)
        raise error(f"{field}{where}: must be a number{_range_text(lo, hi, lo_open)}, "
                    f"got {arr[idx].item()!r}")  # fmt: skip
    return arr


def as_path(field: str, value, error: type[ModarmError] = ModarmError) -> Path:
    """`value` as a Path when it is a non-empty str or os.PathLike, else `error` naming
    `field` and the value."""
    if not isinstance(value, str | os.PathLike) or not str(value):
        raise error(f"{field}: expected a file or folder path, got {type(value).__name__} "
                    f"{value!r}")  # fmt: skip
    return Path(value)


def check_instance(field: str, value, kind: type, error: type[ModarmError] = ModarmError):
    """`value` when it is a `kind`, else `error` naming `field`, the expected and the given
    type."""
    if not isinstance(value, kind):
        raise error(
            f"{field}: expected {kind.__name__}, got {type(value).__name__} {value!r}"[:300]
        )
    return value


def make_output_dir(field: str, path, error: type[ModarmError] = ModarmError) -> Path:
    """The output folder `path`, created (with its parents) before any work; `error` naming
    `field` when it is a file or cannot be created."""
    p = as_path(field, path, error)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise error(f"{field} {p}: cannot create the folder ({e})") from None
    return p


def available_memory() -> int:
    """Bytes of memory this machine can still give (Linux MemAvailable; else the physical
    memory)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))


def check_memory(field: str, need: float, what: str, error: type[ModarmError] = ModarmError):
    """Refuse up front (`error` naming `field`) a request whose estimated memory `need` [bytes]
    does not fit in 80% of what this machine has free (requests under 16 MiB pass without
    reading the machine's figures: evaluate and search call this every time)."""
    if need < 2**24:
        return
    have = available_memory()
    if need > 0.8 * have:
        raise error(f"{field}: {what} needs about {need / 2**30:,.1f} GiB of memory, more than "
                    f"the {have / 2**30:,.1f} GiB this machine has free; ask for less")  # fmt: skip


def check_output_file(field: str, path, error: type[ModarmError] = ModarmError) -> Path:
    """A file path to write to, checked before any work: not a folder, in a folder that
    exists (else `error` naming `field` and the path)."""
    p = as_path(field, path, error)
    if p.is_dir():
        raise error(f"{field}: {p} is a folder; give a file path")
    if not p.parent.is_dir():
        raise error(f"{field}: the folder {p.parent} does not exist")
    return p


def format_table(rows: Sequence[Sequence], sep: str = "  ", md: bool = False) -> str:
    """Left-aligned columns; the first row is the header, underlined with dashes."""
    widths = [max(len(str(r[i])) for r in rows) for i in range(len(rows[0]))]
    lines = []
    for k, r in enumerate(rows):
        cells = [str(c).ljust(w) for c, w in zip(r, widths, strict=True)]
        lines.append(("| " + " | ".join(cells) + " |") if md else sep.join(cells).rstrip())
        if k == 0:
            dash = ["-" * w for w in widths]
            lines.append(("| " + " | ".join(dash) + " |") if md else sep.join(dash))
    return "\n".join(lines)
