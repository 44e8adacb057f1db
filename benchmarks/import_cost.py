"""Seconds a fresh interpreter takes to import the env core, and whether Ray or torch came along.

    python benchmarks/import_cost.py                      # this checkout
    python benchmarks/import_cost.py --other /path/to/old/checkout --repeats 5

Each statement runs `repeats` times in a new interpreter, alternating between the checkouts
(`PYTHONPATH` picks the code), so both see the same load; medians and their ratio are printed
with the load average.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

STATEMENTS = {
    "env core": "import rllib_abmapper.env",
    "deploy_onnx": "import rllib_abmapper.examples.deploy_onnx",
}
PROBE = "; import sys; print(int('ray' in sys.modules), int('torch' in sys.modules))"


def timed(statement: str, root: Path) -> tuple[float, str]:
    """`(seconds, "ray torch" flags)` of one fresh interpreter running `statement` from `root`."""
    env = {**os.environ, "PYTHONPATH": str(root)}
    start = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-c", statement + PROBE],
        capture_output=True,
        text=True,
        env=env,
        check=True,
        cwd=root,
    )
    return time.perf_counter() - start, out.stdout.strip()


def main() -> int:
    """Prints one line per statement and checkout."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--other", type=Path, help="another checkout to compare with")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    roots = {"this": Path(__file__).resolve().parents[1]}
    if args.other:
        roots["other"] = args.other.resolve()
    print(f"load average at start: {os.getloadavg()[0]:.2f}")
    for label, statement in STATEMENTS.items():
        seconds = {name: [] for name in roots}
        flags = {}
        for _ in range(args.repeats):
            for name, root in roots.items():
                t, flags[name] = timed(statement, root)
                seconds[name].append(t)
        medians = {name: statistics.median(v) for name, v in seconds.items()}
        for name in roots:
            ray_in, torch_in = flags[name].split()
            print(
                f"{label:12s} {name:5s} median {medians[name]:.2f} s over {args.repeats} "
                f"(ray imported: {ray_in == '1'}, torch imported: {torch_in == '1'})"
            )
        if "other" in medians:
            print(f"{label:12s} other / this: {medians['other'] / medians['this']:.1f}x")
    print(f"load average at end: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
