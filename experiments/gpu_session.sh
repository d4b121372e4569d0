#!/usr/bin/env bash
# One lent-GPU call: install the carried wheels (make wheelhouse), then run one or more
# stages, separated by ';;' as one argument. Each stage writes to /tmp/res/<stage>/ and
# its log there; after every stage everything is packed into $OUT/results.tgz (the
# device returns at most 8 files), so a call stopped at its limit still brings back
# the finished stages.
#   bench   ARGS -> hlmc bench ARGS
#   table2  ARGS -> experiments/table2_benchmark.py ARGS
#   exp     NAME ARGS -> experiments/NAME.py ARGS
# Example: bash experiments/gpu_session.sh bench --sections 1,2 ';;' exp table4_lqr_gains
set -o pipefail
ls wheelhouse/*.whl | grep -v hybrid_lmc_jax | xargs python3 -m pip install -q --no-index \
  --no-deps --no-compile --no-cache-dir --target /tmp/site || exit 1
export PYTHONPATH=$PWD:/tmp/site PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
RES=/tmp/res; mkdir -p $RES
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee $RES/gpu.txt
pack() { tar czf "$OUT/results.tgz.part" -C $RES . && mv "$OUT/results.tgz.part" "$OUT/results.tgz"; }
run_stage() {
  local stage=$1; shift
  case $stage in
    bench) mkdir -p $RES/bench
           python3 -m hybrid_lmc_jax.cli bench "$@" --out-dir $RES/bench 2>&1 | tee $RES/bench/log ;;
    table2) mkdir -p $RES/table2
            python3 experiments/table2_benchmark.py "$@" --out-dir $RES/table2 --work-dir /tmp/work \
              2>&1 | tee $RES/table2/log ;;
    exp) local name=$1; shift; mkdir -p $RES/$name
         python3 "experiments/$name.py" "$@" --out-dir $RES/$name --work-dir /tmp/work 2>&1 \
           | tee $RES/$name/log ;;
    *) echo "unknown stage $stage"; return 2 ;;
  esac
}
args=()
for a in "$@" ';;'; do
  if [ "$a" = ';;' ]; then
    [ ${#args[@]} -gt 0 ] && { SECONDS=0; run_stage "${args[@]}"; echo "stage ${args[0]} rc=$? ${SECONDS}s"; pack; }
    args=()
  else args+=("$a"); fi
done
ls -la $RES/*
