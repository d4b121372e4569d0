#!/usr/bin/env bash
# One lent-GPU call: install the carried wheels (make wheelhouse), then run a stage,
# writing results to $OUT. Usage: bash experiments/gpu_session.sh STAGE [ARGS...]
#   bench   ARGS -> hlmc bench ARGS --out-dir $OUT
#   table2  ARGS -> experiments/table2_benchmark.py ARGS --out-dir $OUT
#   exp     NAME ARGS -> experiments/NAME.py ARGS --out-dir $OUT
set -o pipefail
ls wheelhouse/*.whl | grep -v hybrid_lmc_jax | xargs python3 -m pip install -q --no-index \
  --no-deps --no-compile --no-cache-dir --target /tmp/site || exit 1
export PYTHONPATH=$PWD:/tmp/site PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
stage=$1; shift
case $stage in
  bench) python3 -m hybrid_lmc_jax.cli bench "$@" --out-dir "$OUT" 2>&1 | tee "$OUT/bench.log" ;;
  table2) python3 experiments/table2_benchmark.py "$@" --out-dir "$OUT" --work-dir /tmp/work \
            2>&1 | tee "$OUT/table2.log" ;;
  exp) name=$1; shift
       python3 "experiments/$name.py" "$@" --out-dir "$OUT" --work-dir /tmp/work 2>&1 | tee "$OUT/$name.log" ;;
  combo) # bench sections 1-2 (short budgets), then Table II, in one call; ARGS go to table2
       timeout 200 python3 -m hybrid_lmc_jax.cli bench --sections 1,2 --budget 60 --reps 3 \
         --out-dir "$OUT" 2>&1 | tee "$OUT/bench.log"
       timeout 400 python3 experiments/table2_benchmark.py "$@" --out-dir "$OUT" \
         --work-dir /tmp/work --export-hybrid "$OUT/pretrained_hybrid_lmc.npz" 2>&1 \
         | tee "$OUT/table2.log" ;;
  *) echo "unknown stage $stage"; exit 2 ;;
esac
