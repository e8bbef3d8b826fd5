#!/bin/bash
# CartPole GAIL through the CLI: empty cache, warm cache, cache off (XLA's default flags, not the tests').
cd "$(dirname "$0")/.."
unset XLA_FLAGS JAX_COMPILATION_CACHE_DIR JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS
export XDG_CACHE_HOME=/tmp/xdg41 PYTHONPATH=$PWD JAX_PLATFORMS=cpu
rm -rf /tmp/xdg41 /tmp/cb41
for run in cold warm off; do
  extra=""; [ $run = off ] && extra="--no-compilation-cache"
  t0=$(date +%s.%N)
  nice -n 10 python3 -m simile_jax.cli train --env cartpole --method gail --demos simile_jax/assets/demos/cartpole.npz \
     --iterations 20 --out /tmp/cb41/$run $extra > /tmp/cb41_$run.log 2>&1
  t1=$(date +%s.%N)
  echo "$run wall $(echo "$t1 - $t0" | bc) $(grep 'compiled in' /tmp/cb41_$run.log)"
done
du -sh /tmp/xdg41/simile-jax/jax
