"""`lprbench methods`: every registered method, whether it can run here and, if not, why."""

from __future__ import annotations

import argparse
import json

from lprbench.methods.registry import list_methods


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "methods", help="list the methods and whether they can run here",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="List every registered method with its input, capabilities and availability. A method "
                    "that cannot run here (missing optional dependency, missing module or weights) is listed "
                    "with the reason instead of failing.",
        epilog="examples:\n  lprbench methods\n  lprbench methods --json")
    p.add_argument("--json", action="store_true",
                   help='print exactly [{"name", "available", "reason"}, ...] as JSON')
    p.set_defaults(func=run)


def run(args) -> int:
    rows = list_methods()
    if args.json:
        print(json.dumps([{k: r[k] for k in ("name", "available", "reason")} for r in rows], indent=2))
        return 0
    from tabulate import tabulate

    table = [[r["name"], "yes" if r["available"] else "no", r.get("input", "-"),
              "yes" if r.get("gpu") else "no", "yes" if r.get("trainable") else "no",
              "yes" if r.get("needs_weights") else "no", r["reason"]] for r in rows]
    print(tabulate(table, headers=["method", "available", "input", "gpu", "trainable", "weights", "reason"]))
    return 0
