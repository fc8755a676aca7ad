"""`lprbench plot`: the paper's figures (PR and F1-recall curves, AR@1 over yaw, trajectory) from run folders."""

from __future__ import annotations

import argparse

from lprbench.plots import KINDS, plot


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "plot", help="precision-recall / F1-recall curves, AR@1 over yaw, trajectory with false positives",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Draw figures from run folders; curves are re-derived from the per-query records, nothing "
                    "is searched again.\n"
                    "  pr          precision-recall curves of several runs, one axes per pair\n"
                    "  f1-recall   F1 over recall, one axes per pair\n"
                    "  yaw         AR@1 over the database rotation (runs of the yaw_sweep protocol)\n"
                    "  trajectory  query positions of one pair: false positives in red, true positives green\n"
                    "The format follows the suffix of --out: .png or .pdf.",
        epilog="examples:\n"
               "  lprbench plot pr --results results/synth-town/scancontext/intra/latest --out pr.png\n"
               "  lprbench plot f1-recall --results runA runB --out f1.pdf\n"
               "  lprbench plot yaw --results results/synth-town/scancontext/yaw_sweep/latest --out yaw.png\n"
               "  lprbench plot trajectory --results runA --pair Town01__Town01 --out traj.png")
    p.add_argument("kind", choices=KINDS, help="which figure")
    p.add_argument("--results", nargs="+", required=True, metavar="DIR",
                   help="run folders, or folders holding run folders (searched recursively)")
    p.add_argument("--out", required=True, metavar="FILE", help="output file, .png or .pdf")
    p.add_argument("--pair", metavar="NAME",
                   help="only this pair (its records/ folder name, e.g. Town01__Town01); trajectory: default the "
                        "first pair")
    p.set_defaults(func=run)


def run(args) -> int:
    path = plot(args.kind, args.results, args.out, pair=args.pair)
    print(f"figure written to {path}")
    return 0
