"""``python -m hybrid_lmc_jax.bench device-info | probe-memory REQUEST``: the bench's child
processes (:func:`hybrid_lmc_jax.bench.memory.main`); users run ``hlmc bench``."""

import sys

from hybrid_lmc_jax.bench.memory import main

sys.exit(main(sys.argv[1:]))
