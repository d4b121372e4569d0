"""The benchmark: `hlmc bench` as a script (same code, same options).

    python experiments/bench.py [--quick] [--sections 1,2,3,4,5] [--out-dir DIR] [--reps R]
                                [--devices N] [--budget S] [--steps N] [--train K=V,...]

Writes experiments/results/bench.{md,json} (experiments/results/quick/ with --quick).
How every number is measured: the docstrings of the hybrid_lmc_jax/bench/ package.
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from hybrid_lmc_jax.cli import main as hlmc  # noqa: E402


def main(argv=None) -> int:
    return hlmc(["bench", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
