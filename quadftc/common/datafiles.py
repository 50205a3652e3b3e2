"""Data files shipped with the package (airframes, scenarios) or given by path, read as TOML."""

from __future__ import annotations

import sys
import tomllib
from importlib import resources
from pathlib import Path


def is_real(value, bound: float = sys.float_info.max) -> bool:
    """Whether ``value``, read from a file or JSON, is a number (not a bool) of magnitude at most
    ``bound``: False for NaN and infinities, and for an integer beyond a float's range. TOML and JSON
    read integers of any size; math.isfinite raises OverflowError for those, where this exact
    int-float comparison is just False (and so is any comparison with NaN)."""
    return not isinstance(value, bool) and isinstance(value, (int, float)) and abs(value) <= bound


def shipped(folder: str) -> list[str]:
    """Names (without .toml) of the files shipped in ``quadftc/<folder>``."""
    base = resources.files("quadftc").joinpath(folder)
    return sorted(p.name[:-5] for p in base.iterdir() if p.name.endswith(".toml"))


def read_toml(name_or_path: str | Path, folder: str, kind: str, error: type[Exception]) -> tuple[dict, str]:
    """Parse a shipped file by name or any file by path; returns (document, source name).

    Raises ``error`` with a one-line message naming the file for a missing, unreadable or
    invalid file.
    """
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        source = str(path)
        try:
            text = path.read_text(encoding="utf-8")  # TOML is UTF-8 whatever the locale
        except OSError as exc:
            raise error(f"{path}: cannot read {kind} file: {exc.strerror}") from None
        except UnicodeDecodeError as exc:
            raise error(f"{path}: cannot read {kind} file: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    else:
        res = resources.files("quadftc").joinpath(folder, f"{name_or_path}.toml")
        if not res.is_file():
            raise error(f"unknown {kind} '{name_or_path}'; shipped: {', '.join(shipped(folder))}")
        source, text = f"{name_or_path}.toml", res.read_text()
    try:
        return tomllib.loads(text), source
    # TOMLDecodeError is a ValueError; so is an integer of more than sys.get_int_max_str_digits()
    # digits; arrays nested thousands deep exhaust the parser's recursion
    except (ValueError, RecursionError) as exc:
        raise error(f"{source}: not valid TOML: {exc}") from None
