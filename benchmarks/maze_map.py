"""Writes a seeded maze-like map with 1-wide corridors as ASCII art (`.` free, `#` wall).

    python benchmarks/maze_map.py OUT.txt [--seed 100] [--rows 25] [--cols 31] [--loops 0.3]

A depth-first (recursive backtracker) maze on the odd cells, then a share `--loops` of the
remaining inner walls between two corridors knocked out, so that the corridors form loops (a
perfect maze has one path between two cells, and two agents meeting in it could never pass).
Used by `env_config.map_file` until the map generator has a maze family.
"""

from __future__ import annotations

import argparse

import numpy as np


def maze(rows: int, cols: int, loops: float, seed: int) -> np.ndarray:
    """`(rows, cols)` bool walls of a braided maze (rows and cols odd)."""
    rng = np.random.default_rng(seed)
    wall = np.ones((rows, cols), dtype=bool)
    start = (1, 1)
    wall[start] = False
    stack = [start]
    while stack:  # carving is a walk over maze cells, not over agents
        r, c = stack[-1]
        options = [
            (r + dr, c + dc, r + dr // 2, c + dc // 2)
            for dr, dc in ((-2, 0), (2, 0), (0, -2), (0, 2))
            if 0 < r + dr < rows - 1 and 0 < c + dc < cols - 1 and wall[r + dr, c + dc]
        ]
        if not options:
            stack.pop()
            continue
        nr, nc, wr, wc = options[rng.integers(len(options))]
        wall[wr, wc] = wall[nr, nc] = False
        stack.append((nr, nc))
    # Inner walls between two corridor cells (in a row or a column): knock a share out.
    rr, cc = np.nonzero(wall[1:-1, 1:-1])
    rr, cc = rr + 1, cc + 1
    between = (~wall[rr - 1, cc] & ~wall[rr + 1, cc] & wall[rr, cc - 1] & wall[rr, cc + 1]) | (
        ~wall[rr, cc - 1] & ~wall[rr, cc + 1] & wall[rr - 1, cc] & wall[rr + 1, cc]
    )
    idx = np.flatnonzero(between)
    knock = rng.choice(idx, size=int(loops * idx.size), replace=False)
    wall[rr[knock], cc[knock]] = False
    return wall


def main() -> None:
    """Writes the map."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("out")
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--rows", type=int, default=25)
    parser.add_argument("--cols", type=int, default=31)
    parser.add_argument("--loops", type=float, default=0.3)
    args = parser.parse_args()
    wall = maze(args.rows, args.cols, args.loops, args.seed)
    text = "\n".join("".join("#" if w else "." for w in row) for row in wall)
    with open(args.out, "w") as f:
        f.write(text + "\n")
    print(f"wrote {args.out}: {args.rows} x {args.cols}, {int((~wall).sum())} free cells")


if __name__ == "__main__":
    main()
