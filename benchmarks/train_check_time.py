"""Time `abmapper train`'s checks before Ray starts (load + check every tuned YAML).

Since the checks build one world per `env_config` candidate, a file costs a few world builds
more than the config checks alone. Run it on two checkouts side by side:

    python benchmarks/train_check_time.py --baseline /path/to/other/checkout

Each YAML is checked `--repeats` times in a fresh process per checkout (alternating), and the
medians and their ratio are printed with the machine's load.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROBE = (
    "import time, torch; torch.set_num_threads(1)\n"
    "from rllib_abmapper import tuned_yaml as t\n"
    "import rllib_abmapper\n"
    "t0 = time.perf_counter()\n"
    "for e in t.load_experiments({path!r}): t.check_trials(e)\n"
    "assert rllib_abmapper.__file__.startswith({root!r}), rllib_abmapper.__file__\n"
    "print(time.perf_counter() - t0)\n"
)


def seconds(checkout: Path, path: Path) -> float:
    env = {**os.environ, "PYTHONPATH": str(checkout), "OMP_NUM_THREADS": "1"}
    out = subprocess.run(
        [sys.executable, "-c", PROBE.format(path=str(path), root=str(checkout))],
        capture_output=True,
        text=True,
        env=env,
        cwd=checkout,  # `-c` puts the working directory first on sys.path
        check=True,
    )
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--baseline", type=Path, required=True, help="the other checkout")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("files", nargs="*", type=Path, help="YAMLs (default: tuned_examples)")
    args = parser.parse_args()
    files = [f.resolve() for f in args.files] or sorted(ROOT.glob("tuned_examples/abmapper/*.yaml"))
    args.baseline = args.baseline.resolve()
    print(f"load before: {os.getloadavg()[0]:.2f}", flush=True)
    print(f"{'file':<40} {'baseline s':>10} {'this s':>8} {'ratio':>6}")
    for path in files:
        base, this = [], []
        for _ in range(args.repeats):
            base.append(seconds(args.baseline, path))
            this.append(seconds(ROOT, path))
        b, t = statistics.median(base), statistics.median(this)
        print(f"{path.relative_to(ROOT)!s:<40} {b:>10.3f} {t:>8.3f} {t / b:>6.2f}", flush=True)
    print(f"load after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
