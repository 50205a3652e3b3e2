"""Regenerate our numbers in the docs from the golden file (tests/data/golden_case3.json), and
the vehicle's parameter table of docs/mavlink.md from the code.

The golden file is what ``quadftc reproduce --case 3 --all --json`` writes: case 3, both
controllers, tuned and paper gains, informed and blind. Two kinds of marker in the Markdown:

- a block ``<!-- BEGIN generated: NAME -->`` ... ``<!-- END generated: NAME -->``, whose content is
  rebuilt by ``BLOCKS[NAME]`` (the case-3 tables, the JSON example of running.md);
- an inline number ``<!-- value: EXPR -->0.0038<!-- /value -->``: EXPR is arithmetic (+ - * /,
  numbers, parentheses) on golden values named ``RUN.CONTROLLER.GROUP.KEY`` (RUN = tuned_informed,
  tuned_blind, paper_informed, paper_blind; e.g. ``tuned_informed.smcftc.itae.phi``), on
  ``RUN.CONTROLLER.divergence_time`` and on the paper's Table 3 as ``table3.CONTROLLER.GROUP.KEY``.
  ``<!-- value N: EXPR -->`` gives N significant figures (default 3). No ``|`` in either form, so
  that a marker can sit in a table cell.

    python docs/tables.py            rewrite the files in place
    python docs/tables.py --check    exit 1 (and name the files) if any is out of date

tests/test_golden.py runs the check, so a number in these docs cannot drift from the golden file.
"""

from __future__ import annotations

import argparse
import ast
import json
import math
import operator
import re
import sys
from pathlib import Path

from quadftc.reproduce import TABLE3

HERE = Path(__file__).resolve().parent
GOLDEN = HERE.parent / "tests" / "data" / "golden_case3.json"
DOCS = (HERE / "reproduction.md", HERE / "running.md", HERE / "mavlink.md")

BLOCK = re.compile(r"(<!-- BEGIN generated: (?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- END generated: (?P=name) -->)",
                   re.S)
VALUE = re.compile(r"(<!-- value(?: (?P<digits>\d+))?: (?P<expr>[^>]+?) -->)(?P<text>.*?)(<!-- /value -->)")
CHANNELS = ("x", "y", "z", "phi", "theta", "psi")
INPUTS = ("U1", "U2", "U3", "U4")


def load_runs(path: Path = GOLDEN) -> dict[str, dict]:
    """The golden runs by name (``tuned_informed`` ...), each {controller: metrics}."""
    document = json.loads(Path(path).read_text())
    return {f"{r['config']}_{'informed' if r['informed'] else 'blind'}": r["controllers"] for r in document["runs"]}


def sig(v: float, digits: int = 3, trim: bool = False) -> str:
    """``v`` to ``digits`` significant figures in positional notation (0.00379, 95.4, 1070);
    ``trim`` drops trailing zeros (times on the 1 ms grid: 0.037, not 0.0370)."""
    if v == 0 or not math.isfinite(v):
        return "0" if v == 0 else str(v)
    rounded = float(f"{v:.{digits}g}")
    text = f"{rounded:.{max(0, digits - 1 - math.floor(math.log10(abs(rounded))))}f}"
    return text.rstrip("0").rstrip(".") if trim and "." in text else text


def paper_value(v: float) -> str:
    """A Table 3 value as the paper prints it (0.810, 65.690, 1066, 2.527e4)."""
    if v >= 1e4:
        return f"{v:.4g}".replace("e+0", "e")
    return f"{v:.0f}" if v >= 1000 else f"{v:.3f}"


# --- inline values --------------------------------------------------------------------------------

_OPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv}


def evaluate(expr: str, runs: dict[str, dict]) -> float:
    """The value of an inline EXPR (see the module docstring); ValueError names what is wrong."""
    scope = {**runs, "table3": TABLE3}

    def value(node):
        if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](value(node.left), value(node.right))
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            return -value(node.operand)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
            return node.value
        path = []
        while isinstance(node, ast.Attribute):
            path.insert(0, node.attr)
            node = node.value
        if isinstance(node, ast.Name):
            item = scope
            for key in [node.id, *path]:
                if not isinstance(item, dict) or key not in item:
                    raise ValueError(f"{expr}: no {'.'.join([node.id, *path])} in the golden file")
                item = item[key]
            if isinstance(item, (int, float)) and not isinstance(item, bool):
                return item
            raise ValueError(f"{expr}: {'.'.join([node.id, *path])} is not a number")
        raise ValueError(f"{expr}: only numbers, golden values and + - * / are allowed")

    return value(ast.parse(expr.strip(), mode="eval").body)


# --- blocks ---------------------------------------------------------------------------------------

#: (column title, run, controller) of the case-3 tables
COLUMNS = (("NLESOPPFTC tuned informed", "tuned_informed", "nlesoppftc"),
           ("NLESOPPFTC tuned blind", "tuned_blind", "nlesoppftc"),
           ("NLESOPPFTC paper informed", "paper_informed", "nlesoppftc"),
           ("NLESOPPFTC paper blind", "paper_blind", "nlesoppftc"),
           ("SMCFTC informed", "tuned_informed", "smcftc"),
           ("SMCFTC blind", "tuned_blind", "smcftc"))


def _titles(runs, with_time: bool, funnels: bool = False) -> list[str]:
    titles = []
    for title, run, controller in COLUMNS:
        m = runs[run][controller]
        if funnels and controller == "smcftc":
            title += " (tuned funnels)"
        if m["diverged"]:
            title += f" † {m['divergence_time']:.2f} s" if with_time else " †"
        titles.append(title)
    return titles


def _table(head: list[str], rows: list[list[str]]) -> str:
    def line(cells):
        return "|" + "|".join(f" {c} " if c else " " for c in cells) + "|"

    return "\n".join([line(head), "|" + "---|" * len(head), *(line(row) for row in rows)]) + "\n"


def itae_table(runs) -> str:
    head = ["", "paper NLESOPPFTC", "paper SMCFTC", *_titles(runs, with_time=True)]
    rows = [[key, paper_value(TABLE3["nlesoppftc"]["itae"][key]), paper_value(TABLE3["smcftc"]["itae"][key]),
             *(sig(runs[run][c]["itae"][key]) for _, run, c in COLUMNS)] for key in CHANNELS]
    return _table(head, rows)


def energy_table(runs) -> str:
    head = ["", "paper NLESOPPFTC", "paper SMCFTC", *_titles(runs, with_time=False)]
    rows = [[key, paper_value(TABLE3["nlesoppftc"]["energy"][key]), paper_value(TABLE3["smcftc"]["energy"][key]),
             *(sig(runs[run][c]["energy"][key]) for _, run, c in COLUMNS)] for key in INPUTS]
    rows.append(["saturated U1/U2/U3/U4 (s)", "", "",
                 *("/".join(sig(runs[run][c]["saturation_time"][k], trim=True) for k in INPUTS) for _, run, c in COLUMNS)])
    return _table(head, rows)


def funnel_rmse_table(runs) -> str:
    def cell(run, c, group, keys, fmt):
        return "/".join(fmt(runs[run][c][group][k]) for k in keys)

    rows = []
    for title, group, keys, fmt in (("inside x/y/z", "funnel_inside_fraction", CHANNELS[:3], lambda v: f"{v:.2f}"),
                                    ("inside phi/theta/psi", "funnel_inside_fraction", CHANNELS[3:], lambda v: f"{v:.2f}"),
                                    ("RMSE x/y/z (m)", "rmse", CHANNELS[:3], sig),
                                    ("RMSE phi/theta/psi (rad)", "rmse", CHANNELS[3:], sig)):
        rows.append([title, *(cell(run, c, group, keys, fmt) for _, run, c in COLUMNS)])
    return _table(["", *_titles(runs, with_time=False, funnels=True)], rows)


def json_example(runs) -> str:
    """The JSON form of running.md: the tuned informed NLESOPPFTC flight, 4 significant figures."""
    m = runs["tuned_informed"]["nlesoppftc"]

    def show(v) -> str:
        return json.dumps(float(f"{v:.4g}") if isinstance(v, float) else v)

    def group(name) -> str:
        return "{" + ", ".join(f'"{k}": {show(v)}' for k, v in m[name].items()) + "}"

    lines = ["```json", "{", '  "case": "3",', '  "scenario": "case3",', '  "config": "tuned",', '  "informed": true,',
             '  "controllers": {', '    "nlesoppftc": {']
    lines += [f'      {(json.dumps(name) + ": ").ljust(10)}{group(name)},'
              for name in ("itae", "rmse", "energy", "saturation_time")]
    lines += [f'      "{name}": {show(m[name])},' for name in ("duration", "diverged", "divergence_time", "divergence_reason")]
    lines += [f'      "funnel_inside_fraction": {group("funnel_inside_fraction")},',
              f'      "funnel_first_exit": {group("funnel_first_exit")}',
              "    },", '    "smcftc": { "...": "same keys" }', "  }", "}", "```"]
    return "\n".join(lines) + "\n"


def params_table(runs) -> str:
    """The vehicle's parameters, as ``sim-vehicle --list-params`` prints them (not from the golden file)."""
    from sim_vehicle.cli import params_table as table

    return table() + "\n"


BLOCKS = {"case3-itae": itae_table, "case3-energy": energy_table, "case3-funnels-rmse": funnel_rmse_table,
          "json-example": json_example, "vehicle-params": params_table}


def render(text: str, runs: dict[str, dict]) -> str:
    """``text`` with every block and inline value rebuilt from ``runs``."""
    def block(match):
        name = match["name"]
        if name not in BLOCKS:
            raise ValueError(f"unknown generated block '{name}'; known: {', '.join(BLOCKS)}")
        return match[1] + BLOCKS[name](runs) + match[4]

    def value(match):
        digits = int(match["digits"]) if match["digits"] else 3
        return match[1] + sig(evaluate(match["expr"], runs), digits) + match[5]

    return VALUE.sub(value, BLOCK.sub(block, text))


def main() -> int:
    parser = argparse.ArgumentParser(description="Regenerate the docs' numbers from the golden file.")
    parser.add_argument("--check", action="store_true", help="only report files that are out of date (exit 1)")
    parser.add_argument("--golden", type=Path, default=GOLDEN, help="the golden file (default %(default)s)")
    args = parser.parse_args()
    runs = load_runs(args.golden)
    stale = []
    for path in DOCS:
        text = path.read_text()
        new = render(text, runs)
        if new != text:
            stale.append(path)
            if not args.check:
                path.write_text(new)
    verb = "out of date" if args.check else "rewritten"
    for path in stale:
        print(f"{path.relative_to(HERE.parent)}: {verb}")
    return 1 if stale and args.check else 0


if __name__ == "__main__":
    sys.exit(main())
