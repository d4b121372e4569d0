"""`make reproduce`: every experiment of the paper, in order (full size; --quick passes on).

    python experiments/reproduce.py [--quick] [--out-dir DIR]
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import human_commands  # noqa: E402
import table2_benchmark  # noqa: E402
import table3_ablation  # noqa: E402
import table4_lqr_gains  # noqa: E402


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    for mod in (table2_benchmark, table3_ablation, table4_lqr_gains, human_commands):
        print(f"== {mod.__name__}", flush=True)
        rc = mod.main(argv)
        if rc:
            return rc
    return 0


if __name__ == "__main__":
    sys.exit(main())
