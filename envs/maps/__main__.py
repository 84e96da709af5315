"""`python -m envs.maps`: regenerate the committed grid layouts (deterministic).

`python -m envs.maps --drivable-only` recomputes only their `drivable_length` header
line (`envs/drivable_length.py`) and leaves every other line as it is.
"""

from __future__ import annotations

import argparse
import time

from envs import maps


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m envs.maps", description=__doc__.split("\n")[0])
    parser.add_argument(
        "--drivable-only",
        action="store_true",
        help="recompute only the drivable_length header line of the committed layouts",
    )
    args = parser.parse_args(argv)
    start = time.perf_counter()
    paths = maps.write_drivable_lengths() if args.drivable_only else maps.write_committed()
    for path in paths:
        layout = maps.load_layout(path.stem)
        print(
            f"{path.name}: seed {layout.seed}, fewest_steps {layout.fewest_steps}, "
            f"shortest_length {layout.shortest_length:.3f} m, "
            f"drivable_length {layout.drivable_length:.3f} m"
        )
    print(f"done in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
