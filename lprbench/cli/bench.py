"""`lprbench bench --method M`: ms per scan for projection and network, throughput, parameter count."""

from __future__ import annotations

import argparse
import json
import os

from tabulate import tabulate

from lprbench.config import parse_assignments
from lprbench.errors import UsageError
from lprbench.loader import add_workers_option

DEFAULT_DATASET = "synth:town?sessions=1&sensor=os2-128&seed=0&duration=30"

EPILOG = f"""\
examples:
  lprbench bench --method imlpr                       # ViT-S, untrained weights (weights do not change timings)
  lprbench bench --method imlpr --set device=cuda --set precision=bf16 --batch-sizes 1,32
  lprbench bench --method scancontext --scans 16
  lprbench bench --method bevplace++ --dataset 'helipr:/data/HeLiPR/Roundabout01:ouster' --json
  lprbench bench --method imlpr --set device=cuda --end-to-end --workers 15 --batch-sizes 1,32 \
      --precisions fp32,bf16 --scans 256        # what `make bench-gpu` runs, and again with:
  lprbench bench --method imlpr --set device=cuda --set normals=device --end-to-end --batch-sizes 1,32 \
      --precisions fp32,bf16 --scans 256        # the normal-ratio channel computed on the GPU

Scans come from --dataset (default {DEFAULT_DATASET!r}) and are loaded before timing. Figures are medians of
--repeat calls after one warm-up; the CPU time (both cores counted) is printed beside the wall time because
this kind of machine is often shared. Methods that need weights are timed with an untrained network unless
--set weights=FILE is given.

--end-to-end times the extraction path itself instead: scans read and projected in --workers loader processes,
the network on batches in this process, one figure per batch size and --precisions entry (fp32, bf16, fp16:
CUDA only), as scans/s from the first prepared scan on (worker start-up printed apart), with the time of each
stage (load and projection are worker-seconds, summed over the workers) and the device's name. Asking for
device=cuda on a machine without CUDA is refused with a message. With imlpr's normals=device the workers
project everything but the normal-ratio channel, and the network stage includes computing it on the device.
"""


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("bench", help="time a method: projection and network per scan, throughput",
                              formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG)
    p.add_argument("--method", required=True, help="registered method (see `lprbench methods`)")
    p.add_argument("--dataset", default=DEFAULT_DATASET, metavar="SPEC", help="where the scans come from")
    p.add_argument("--scans", type=int, default=8, help="distinct scans to time on (default 8)")
    p.add_argument("--batch-sizes", default="1,8", help="comma-separated batch sizes (default 1,8)")
    p.add_argument("--repeat", type=int, default=5, help="timed calls per figure (default 5)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="assignments",
                   help="override a method setting (repeatable)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON only")
    p.add_argument("--end-to-end", action="store_true",
                   help="time the extraction path (loader workers + batched network) in scans/s")
    p.add_argument("--precisions", default="fp32", help="with --end-to-end: comma-separated network precisions "
                                                        "(fp32, bf16, fp16; default fp32)")
    add_workers_option(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from lprbench.benchmark import bench_method
    from lprbench.data import load_dataset
    from lprbench.methods.registry import create_method, get_method

    try:
        batch_sizes = [int(b) for b in args.batch_sizes.split(",")]
    except ValueError:
        raise UsageError(f"--batch-sizes expects comma-separated integers, got {args.batch_sizes!r}") from None
    if args.scans < 1 or args.repeat < 1 or min(batch_sizes) < 1:
        raise UsageError("--scans, --repeat and every batch size must be at least 1")
    overrides = parse_assignments(args.assignments)
    cls = get_method(args.method)
    if cls.needs_weights and "weights" not in overrides:
        overrides["weights"] = "random"
    if args.end_to_end:
        return _end_to_end(args, overrides, batch_sizes)
    method = create_method(args.method, overrides)
    frames = load_dataset(args.dataset).frames[0]
    scans = [frames.load(k) for k in range(min(args.scans, len(frames)))]
    result = bench_method(method, scans, batch_sizes, args.repeat).to_dict()
    result["threads"] = _threads()
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"{result['method']} on {result['device']} ({result['threads']} threads), {result['scans']} scans of "
          f"{result['points_per_scan']:.0f} points; parameters: {result['parameters'] or 'n/a'}")
    rows = []
    if result["projection_ms_per_scan"]:
        p = result["projection_ms_per_scan"]
        rows.append(["projection", 1, p["wall_ms"], p["cpu_ms"], ""])
    for b, t in result["network_ms_per_scan"].items():
        rows.append(["network", b, t["wall_ms"], t["cpu_ms"], ""])
    for b, t in result["end_to_end_ms_per_scan"].items():
        rows.append(["end to end", b, t["wall_ms"], t["cpu_ms"], result["throughput_scans_per_s"][b]])
    print(tabulate(rows, headers=["stage", "batch", "ms/scan (wall, median)", "ms/scan (CPU)", "scans/s"],
                   floatfmt=".1f"))
    return 0


def _end_to_end(args, overrides: dict[str, str], batch_sizes: list[int]) -> int:
    from lprbench.benchmark import bench_end_to_end, device_name
    from lprbench.data import load_dataset
    from lprbench.loader import check_workers, default_workers
    from lprbench.methods.registry import create_method

    precisions = [p.strip() for p in args.precisions.split(",") if p.strip()]
    if precisions != ["fp32"] and "precision" in overrides:
        raise UsageError("give the precisions with --precisions, not --set precision=")
    workers = check_workers(args.workers)
    workers = default_workers() if workers is None else workers
    dataset = load_dataset(args.dataset)
    figures = []
    for precision in precisions:
        for b in batch_sizes:
            method = create_method(args.method, {**overrides, "batch_size": str(b),
                                                 **({"precision": precision} if precision != "fp32" else {})})
            figures.append({"precision": precision, **bench_end_to_end(method, dataset, args.scans, workers)})
    device = str(getattr(method, "device", "cpu"))
    result = {"method": args.method, "device": device, "device_name": device_name(device),
              "threads": _threads(), "dataset": args.dataset, "settings": overrides, "figures": figures}
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    settings = ", ".join(f"{k}={v}" for k, v in overrides.items())
    print(f"{args.method} end to end on {result['device_name']} ({device}), {workers} loader workers, "
          f"{result['threads']} torch threads; scans from {args.dataset}; settings: {settings}")
    rows = []
    for f in figures:
        st = f["stages"]
        rows.append([f["precision"], f["batch_size"], f["scans"], f["scans_per_s"], f["startup_s"],
                     *(st[s]["ms_each"] for s in ("load", "project", "network", "wait"))])
    print(tabulate(rows, headers=["precision", "batch", "scans", "scans/s", "start-up s", "load ms/scan",
                                  "project ms/scan", "network ms/scan", "waited ms/scan"], floatfmt=".1f"))
    return 0


def _threads() -> int:
    try:
        import torch

        return torch.get_num_threads()
    except ImportError:
        return os.cpu_count() or 1
