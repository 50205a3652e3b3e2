"""Sweep axes: field paths into a run table (``faults[0].tau``), the values of an axis, and their
combination into the points of a sweep (product or zip). Deterministic: the same axes give the
same points in the same order (the last axis fastest)."""

from __future__ import annotations

import copy
import itertools
import math
import random
import re

from quadftc.campaign import checks
from quadftc.campaign.model import MAX_RUNS, RUN_FIELDS, CampaignError

_PATH_PART = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)")


def sweep_points(axes: dict, combine: str) -> tuple[dict[str, list], list[dict]]:
    """The parsed path of every axis and the sweep's points, each {axis: value}, in expansion order."""
    paths = {p: parse_path(p, f"axes.{p!r}") for p in axes}
    values = {p: axis_values(spec, f"axes.{p!r}") for p, spec in axes.items()}
    return paths, [dict(zip(values, point)) for point in _combine(values, combine)]


def parse_path(path: str, where: str) -> list:
    """``faults[0].tau`` -> ["faults", 0, "tau"]; the first part must be a run field."""
    tokens: list = []
    for part in path.split("."):
        m = _PATH_PART.fullmatch(part)
        if not m:
            raise CampaignError(f"{where}: not a field path (e.g. \"duration\", \"gains.z.k1\", \"faults[0].tau\")")
        tokens.append(m.group(1))
        tokens += [int(i) for i in re.findall(r"\d+", m.group(2))]
    if tokens[0] not in RUN_FIELDS[1:]:
        raise CampaignError(f"{where}: '{tokens[0]}' is not a run field; known: {', '.join(RUN_FIELDS[1:])}")
    if tokens[0] == "scenario" and len(tokens) > 1:
        raise CampaignError(f"{where}: a scenario is swept as a whole")
    return tokens


def set_path(table: dict, tokens: list, value, where: str) -> None:
    """Set ``value`` at ``tokens`` in a run table: tables on the way are created, list items must exist."""
    node = table
    for k, token in enumerate(tokens):
        shown = "".join(f"[{t}]" if isinstance(t, int) else f".{t}" for t in tokens[:k + 1]).lstrip(".")
        if isinstance(token, int):
            if not isinstance(node, list) or token >= len(node):
                size = len(node) if isinstance(node, list) else "no list"
                raise CampaignError(f"{where}: the run has no {shown} (there is {size} there)")
        elif not isinstance(node, dict):
            raise CampaignError(f"{where}: the run's {shown.rsplit('.', 1)[0]} is not a table")
        elif k < len(tokens) - 1 and token not in node:
            node[token] = {}
        if k == len(tokens) - 1:
            node[token] = copy.deepcopy(value)
        else:
            node = node[token]


def axis_values(spec, where: str) -> list:
    """The values of one axis: a list, {values}, {range, num} (both ends), {range, step} (integers
    if all three are) or {uniform, num, seed} (seeded uniform random samples)."""
    if isinstance(spec, dict) and set(spec) == {"values"}:
        spec = spec["values"]
    if isinstance(spec, dict) and "uniform" in spec and "seed" not in spec:
        raise CampaignError(f"{where}.seed: random samples need a seed (the expansion must be reproducible)")
    if isinstance(spec, list):
        values = spec
    elif isinstance(spec, dict) and set(spec) in ({"range", "num"}, {"range", "step"}, {"uniform", "num", "seed"}):
        lo, hi = checks.pair(spec.get("range", spec.get("uniform")), where)
        if "step" in spec:
            step = checks.number(spec["step"], f"{where}.step")
            if step <= 0 or hi < lo:
                raise CampaignError(f"{where}: a step range needs range = [low, high] with low <= high and step > 0")
            span = (hi - lo) / step  # inf when hi - lo overflows
            if not span < MAX_RUNS:
                raise CampaignError(f"{where}: range / step gives more than {MAX_RUNS} values")
            count = math.floor(span + 1e-9) + 1
            integers = all(isinstance(v, int) and not isinstance(v, bool) for v in (*spec["range"], spec["step"]))
            values = [int(lo) + k * int(step) if integers else _tidy(lo + k * step) for k in range(count)]
        else:
            num = spec["num"]
            if isinstance(num, bool) or not isinstance(num, int) or not 1 <= num <= MAX_RUNS:
                raise CampaignError(f"{where}.num: expected an integer from 1 to {MAX_RUNS}, got {num!r}")
            if "range" in spec:
                # both ends exact, and no overflow of hi - lo
                values = [_tidy(lo * (1.0 - k / (num - 1)) + hi * (k / (num - 1))) if num > 1 else lo
                          for k in range(num)]
            else:
                rng = random.Random(checks.integer(spec["seed"], f"{where}.seed"))
                values = [rng.uniform(lo, hi) for _ in range(num)]
    else:
        raise CampaignError(f"{where}: expected a list of values, or a table {{values}}, {{range, num}}, "
                            "{range, step} or {uniform, num, seed}")
    if not values:
        raise CampaignError(f"{where}: no values")
    for v in values:
        if isinstance(v, float) and not math.isfinite(v):
            raise CampaignError(f"{where}: values must be finite, got {v!r}")
    return values


def _combine(values: dict[str, list], combine: str) -> list[tuple]:
    if combine == "zip":
        sizes = {p: len(v) for p, v in values.items()}
        if len(set(sizes.values())) != 1:
            raise CampaignError(f"combine: zip needs axes of one length, got {sizes}")
        return list(zip(*values.values()))
    count = math.prod(len(v) for v in values.values())
    if count > MAX_RUNS:
        raise CampaignError(f"axes: {count} combinations; at most {MAX_RUNS} per campaign")
    return list(itertools.product(*values.values()))


def _tidy(x: float) -> float:
    """Round away the float noise of k * step (0.30000000000000004 -> 0.3)."""
    return float(f"{x:.12g}")
