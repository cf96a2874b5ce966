"""Benchmark: the cost of registering one file in a run's manifest, against the number of files
the run has written already (not a test).

    PYTHONPATH=.:plugins python bench/bench_manifest.py [--files 4000] [--block 500]

A run writes ``--files`` small files through ``RunContext.write_text`` (atomic write, content
hash, manifest entry flushed to disk before the rename). The cost per file is measured in blocks
of ``--block`` files, as CPU time (process_time: what the manifest's own work costs, on a shared
machine) and wall time (which includes waiting for the disk's flushes). "journal" is gelkit's
manifest (one line appended per file); "rewrite" is, in the same run, the same manifest rewritten
whole on every file, as gelkit did before the journal: its cost grows with the files written.
The last column is the cost of the last block over the first: flat is about 1.
"""

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from gelkit import output
from gelkit.output import RunContext, prepare_out_dir


class RewriteEveryTime(output.Manifest):
    """The manifest written whole on every entry (the old way), for comparison."""

    def _append(self, entry: dict) -> None:
        self._write_compacted()
        self._fd = -1  # marks "started", nothing to close

    def close(self) -> None:
        self._fd = None


def measure(kind: str, n: int, block: int, root: Path) -> list[tuple[float, float]]:
    """CPU and wall seconds per file for each block of ``block`` files."""
    out = prepare_out_dir(root / kind, None)
    run = RunContext(out)
    if kind == "rewrite":
        run.manifest = output._ACTIVE[out] = RewriteEveryTime(out, run.manifest.run_id)
    costs = []
    for b in range(n // block):
        c0, w0 = time.process_time(), time.perf_counter()
        for k in range(b * block, (b + 1) * block):
            run.write_text(f"f/{k:06d}.txt", f"{k}\n")
        costs.append(((time.process_time() - c0) / block, (time.perf_counter() - w0) / block))
    run.finish({})
    return costs


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--files", type=int, default=4000)
    ap.add_argument("--block", type=int, default=500)
    ap.add_argument("--json", action="store_true", help="print the figures as JSON too")
    args = ap.parse_args()
    results = {}
    with tempfile.TemporaryDirectory(dir=os.environ.get("TMPDIR")) as tmp:
        for kind in ("journal", "rewrite"):
            results[kind] = measure(kind, args.files, args.block, Path(tmp))
    print(f"per-file registration cost (ms), blocks of {args.block} files; CPU / wall")
    print(f"{'files written':>14} " + " ".join(f"{k:>17}" for k in results))
    for b in range(args.files // args.block):
        cells = " ".join(f"{1e3 * results[k][b][0]:>8.3f}/{1e3 * results[k][b][1]:<8.3f}" for k in results)
        print(f"{b * args.block:>6}-{(b + 1) * args.block:<7} {cells}")
    ratios = {k: (v[-1][0] / v[0][0], v[-1][1] / v[0][1]) for k, v in results.items()}
    print(f"{'last/first':>14} " + " ".join(f"{r[0]:>8.2f}/{r[1]:<8.2f}" for r in ratios.values()))
    if args.json:
        print(json.dumps({"files": args.files, "block": args.block, "per_file_s": results,
                          "last_over_first": ratios}))


if __name__ == "__main__":
    main()
