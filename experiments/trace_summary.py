"""Where the time of a jax.profiler trace goes: total duration per event name, on the device threads and on the
host, from the Perfetto JSON that `--profile DIR` of train and sweep writes (DIR/plugins/profile/*/*.trace.json.gz).

    .venv/bin/python experiments/trace_summary.py DIR [--top 15] [--by-kind]

Complete events ("ph": "X") are summed by name within each process (a device, or the host); nested events count
in their own name and in their parents', so each process's rows are a breakdown, not a partition. `--by-kind`
sums the names that differ only in a trailing number (XLA's `input_reduce_fusion_12`, `gemm_fusion_dot_3`, ...)
and says how many events each row holds: where a GPU's time goes by kind of kernel.
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import re
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("trace_dir", type=Path)
    p.add_argument("--top", type=int, default=15)
    p.add_argument("--by-kind", action="store_true", help="merge names that differ only in a trailing number")
    args = p.parse_args(argv)
    files = sorted(args.trace_dir.rglob("*.trace.json.gz"))
    if not files:
        print(f"error: no *.trace.json.gz under {args.trace_dir}", file=sys.stderr)
        return 2
    trace = json.loads(gzip.open(files[-1]).read())
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    names = {e["pid"]: e["args"]["name"] for e in events if e.get("ph") == "M" and e.get("name") == "process_name"}
    per_process: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    counts: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    span: dict[str, list[float]] = {}
    for e in events:
        if e.get("ph") != "X":
            continue
        process = names.get(e["pid"], str(e["pid"]))
        name = re.sub(r"[._]\d+$", "", e["name"]) if args.by_kind else e["name"]
        per_process[process][name] += e.get("dur", 0.0)
        counts[process][name] += 1
        lo, hi = span.get(process, [float("inf"), 0.0])
        span[process] = [min(lo, e["ts"]), max(hi, e["ts"] + e.get("dur", 0.0))]
    print(f"{files[-1]}")
    for process, totals in sorted(per_process.items()):
        lo, hi = span[process]
        print(f"\n{process}: events over {(hi - lo) / 1e6:.2f} s")
        for name, us in totals.most_common(args.top):
            print(f"  {us / 1e6:9.3f} s  {counts[process][name]:7d} x  {name[:100]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
