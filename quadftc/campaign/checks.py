"""The value checks of a campaign file: each returns the value (or raises CampaignError naming
``where``, the field's path in the file, and what was expected)."""

from __future__ import annotations

import re

from quadftc.campaign.model import CampaignError
from quadftc.common.datafiles import is_real

NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")


def known_fields(table: dict, allowed, where: str) -> None:
    unknown = [k for k in table if k not in allowed]
    if unknown:
        raise CampaignError(f"{where + '.' if where else ''}{unknown[0]}: unknown field; allowed: {', '.join(allowed)}")


def table(value, where: str) -> dict:
    if not isinstance(value, dict):
        raise CampaignError(f"{where}: expected a table, got {value!r}")
    return value


def list_of_tables(value, where: str) -> list:
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise CampaignError(f"{where}: expected a list of tables (TOML [[...]] or [{{...}}, ...])")
    return value


def string(value, where: str) -> str:
    if not isinstance(value, str):
        raise CampaignError(f"{where}: expected a string, got {value!r}")
    return value


def name(value, where: str) -> str:
    if not isinstance(value, str) or not NAME_RE.fullmatch(value):
        raise CampaignError(f"{where}: expected a name of letters, digits, '.', '_' or '-' (at most 100, not "
                            f"starting with a dot or dash), got {value!r}")
    return value


def choice(value, where: str, names: tuple) -> str:
    if value not in names:
        raise CampaignError(f"{where}: unknown {value!r}; expected one of {', '.join(names)}")
    return value


def number(value, where: str) -> float:
    if not is_real(value):
        raise CampaignError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def integer(value, where: str, expected: str = "an integer") -> int:
    """An integer (not a bool); ``expected`` says which, for the message."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise CampaignError(f"{where}: expected {expected}, got {value!r}")
    return value


def pair(value, where: str) -> tuple[float, float]:
    if not isinstance(value, list) or len(value) != 2:
        raise CampaignError(f"{where}: expected [low, high], got {value!r}")
    return number(value[0], where), number(value[1], where)


def enum(value, names: dict[str, int], where: str) -> int:
    """A MAVLink enum value by name (any case) or number."""
    if isinstance(value, str) and value.upper() in names:
        return names[value.upper()]
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    raise CampaignError(f"{where}: expected a number or one of {', '.join(names)}, got {value!r}")
