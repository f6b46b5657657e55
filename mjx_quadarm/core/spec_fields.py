"""The reader that sweep and sysid specs share: TOML text from a path, and checks of one field that
raise ``SpecError`` naming it as a dotted path (``experiment.table7.m_p``).
"""

from __future__ import annotations

import math
from pathlib import Path

from mjx_quadarm.core.errors import SpecError


MAX_ROWS = 5_000_000  # the expanded row table itself must fit in host memory


MAX_SEED = 2**31 - 1  # seeds and base seeds are int32 leaves of the batch (no aliasing)


def check_keys(table: dict, path: str, allowed: set[str]):
    """``table`` is a table whose keys are all ``allowed``, else ``SpecError`` naming ``path``."""
    if not isinstance(table, dict):
        raise SpecError(f"{path}: must be a table [{path}], got {table!r}")
    for k in table:
        if k not in allowed:
            raise SpecError(f"{path}.{k}: unknown key (known: {', '.join(sorted(allowed))})")


def number(x, path: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise SpecError(f"{path}: must be a number, got {x!r}")
    if not math.isfinite(x):
        raise SpecError(f"{path}: must be finite, got {x!r}")
    return float(x)


def integer(x, path: str, lo: int = 0) -> int:
    if isinstance(x, bool) or not isinstance(x, int):
        raise SpecError(f"{path}: must be an integer, got {x!r}")
    if x < lo:
        raise SpecError(f"{path}: must be at least {lo}, got {x}")
    return x


def grid(x, path: str, item, allow_scalar=True) -> list:
    if not isinstance(x, list):
        if allow_scalar:
            x = [x]
        else:
            raise SpecError(f"{path}: must be a list, got {x!r}")
    if not x:
        raise SpecError(f"{path}: empty grid")
    vals = [item(v, f"{path}[{i}]") for i, v in enumerate(x)]
    seen = set()
    for i, v in enumerate(vals):
        key = tuple(v) if isinstance(v, list) else v
        if key in seen:
            raise SpecError(f"{path}[{i}]: duplicate value {x[i]!r} (each grid value would run twice)")
        seen.add(key)
    return vals


def seeds(x, path) -> tuple[int, ...]:
    if isinstance(x, list):
        if not x:
            raise SpecError(f"{path}: empty list of seeds")
        seeds = tuple(integer(s, f"{path}[{i}]") for i, s in enumerate(x))
        if max(seeds) > MAX_SEED:
            raise SpecError(f"{path}: seeds must be at most {MAX_SEED}, got {max(seeds)}")
        if len(set(seeds)) != len(seeds):
            raise SpecError(f"{path}: seeds repeat")
        return seeds
    n = integer(x, path)
    if n < 1:
        raise SpecError(f"{path}: the number of seeds must be at least 1, got {n}")
    if n > MAX_ROWS:  # before building the tuple
        raise SpecError(f"{path}: {n:,} seeds exceed the {MAX_ROWS:,} rollouts one sweep may hold in memory")
    return tuple(range(n))


def base_seed(x, path) -> int:
    v = integer(x, path)
    if v > MAX_SEED:
        raise SpecError(f"{path}: must be at most {MAX_SEED} (an int32 key), got {v}")
    return v


def positive(x, path):
    v = number(x, path)
    if v <= 0:
        raise SpecError(f"{path}: must be positive, got {v}")
    return v


def nonneg(x, path):
    v = number(x, path)
    if v < 0:
        raise SpecError(f"{path}: must be >= 0, got {v}")
    return v


def read_toml(path: str | Path, field: str) -> dict:
    """A TOML file's document; ``SpecError`` in one line naming ``field`` if it cannot be read or parsed."""
    import tomllib

    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except OSError as e:
        raise SpecError(f"{field}: cannot read {path}: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{field}: {path} is malformed TOML: {e}") from None


def read_spec_text(path: str | Path) -> str:
    """The text of a spec file; ``SpecError`` in one line if it cannot be read."""
    try:
        return Path(path).read_text(encoding="utf-8")
    except OSError as e:
        raise SpecError(f"spec: cannot read {path}: {e.strerror}") from None
    except UnicodeDecodeError as e:
        raise SpecError(f"spec: {path} is not UTF-8 text (byte {e.start}); TOML files are UTF-8") from None
