"""Test-session settings: CPU, and cheaper XLA compilation.

Compilation dominates this suite's time on a 2-core CPU (an MJX step takes seconds to
compile, the programs run for milliseconds), so the backend's optimization level is
lowered: results agree to float rounding, and nothing here measures speed.
"""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
if "--xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               " --xla_backend_optimization_level=0").strip()
os.environ.setdefault("MPLBACKEND", "Agg")
