"""Where the time of a jax.profiler trace goes: total duration per event name, on the device threads and on the
host, from the Perfetto JSON that `--profile DIR` of train and sweep writes (DIR/plugins/profile/*/*.trace.json.gz).

    .venv/bin/python experiments/trace_summary.py DIR [--top 15] [--by-kind]

Complete events ("ph": "X") are summed by name within each process (a device, or the host); nested events count
in their own name and in their parents', so each process's rows are a breakdown, not a partition. `--by-kind`
sums the names that differ only in a trailing number (XLA's `input_reduce_fusion_12`, `gemm_fusion_dot_3`, ...)
and says how many events each row holds: where a GPU's time goes by kind of kernel.

`--hlo FILE` (XLA's optimised module of the traced program, `XLA_FLAGS=--xla_dump_to=DIR --xla_dump_hlo_as_text`,
the `*after_optimizations.txt`, plain or gzipped) sums the device kernels instead by the model op that made each
fusion, read from its `op_name` metadata: the encoder layer (`sa1 LayerNorm`, `sa2 Dense`, ...), whether it is in
the forward or the backward pass (`transpose(jvp(...))`), the FPS loop (`vmap()/while`), copies, and kernels
without metadata by kind. `experiments/gpu_update_profile.sh` writes both files.
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import re
import sys
from pathlib import Path

_FUSION = re.compile(r"\s*(?:ROOT )?%([\w.\-]+) = (.*)")
_OP_NAME = re.compile(r'op_name="([^"]*)"')
_LAYER = re.compile(r"encoder/(sa\d|fc\d)(_norm)?(?:/(LayerNorm|Dense))?")


def hlo_op_names(path: Path) -> dict[str, str]:
    """Instruction name -> its op_name metadata ("" without), from an HLO text dump."""
    opener = gzip.open if path.suffix == ".gz" else open
    out = {}
    with opener(path, "rt") as f:
        for line in f:
            m = _FUSION.match(line)
            if m and m.group(1) not in out:
                op = _OP_NAME.search(m.group(2))
                out[m.group(1)] = op.group(1) if op else ""
    return out


def model_op(kernel: str, op_names: dict[str, str]) -> str:
    """The row of a device kernel under `--hlo`: the trace names XLA's `fusion.12` as `fusion_12`."""
    if kernel.startswith("memcpy") or kernel.startswith("Memcpy"):
        return "copies"
    op = op_names.get(re.sub(r"_(\d+)$", r".\1", kernel), op_names.get(kernel, ""))
    if not op:
        return f"no metadata: {re.sub(r'[._]\d+$', '', kernel)}"
    if "vmap()/while" in op:
        return "FPS loop (grouping)"
    layer = _LAYER.search(op)
    if not layer:  # the encoder's pools, gathers and concatenations sit outside its named layers
        return "encoder, between its layers (pools, gathers)" if "encoder/" in op else "other ops"
    name, head_norm, module = layer.groups()
    if head_norm or module == "LayerNorm":
        module = "LayerNorm"
    elif name.startswith("fc") or module == "Dense":
        module = "Dense"
    else:
        module = "other (gather, pool)"
    part = "backward" if "transpose(jvp" in op else "forward"
    return f"{name} {module} {part}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("trace_dir", type=Path)
    p.add_argument("--top", type=int, default=15)
    p.add_argument("--by-kind", action="store_true", help="merge names that differ only in a trailing number")
    p.add_argument("--hlo", type=Path, metavar="FILE",
                   help="sum the device kernels by the model op that made them, from this HLO dump")
    args = p.parse_args(argv)
    if args.hlo is not None and not args.hlo.is_file():
        print(f"error: no HLO dump at {args.hlo}", file=sys.stderr)
        return 2
    op_names = hlo_op_names(args.hlo) if args.hlo is not None else None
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
        device = "/device:" in process
        if op_names is not None and device:
            name = model_op(e["name"], op_names)
        else:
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
