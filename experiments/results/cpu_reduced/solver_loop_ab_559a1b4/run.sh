cd /work/main
OUT=${OUT:-/tmp/sl_ab}
for i in 1 2; do
 for m in bounded while; do
  rm -rf $OUT/out_$m$i
  s=$(date +%s.%N)
  HLMC_SOLVER_LOOP=$m JAX_PLATFORMS=cpu .venv/bin/hlmc train --method hybrid_lmc --task velocity --preset fast --steps 102400 --no-video --no-progress --out $OUT/out_$m$i > $OUT/log_$m$i 2>&1
  rc=$?
  e=$(date +%s.%N)
  echo "$m $i rc=$rc wall=$(echo "$e - $s" | bc) load=$(cut -d' ' -f1-3 /proc/loadavg)" >> $OUT/summary
 done
done
