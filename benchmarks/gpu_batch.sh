#!/usr/bin/env bash
# The GPU commands behind benchmarks/results/*_h100*.json, grouped as they were run (one device
# command each, under 10 minutes). Each row is its own process (so that its peak memory is its
# own) with its own timeout, writing under $OUT as it goes.
#   bash benchmarks/gpu_batch.sh A     # on the GPU machine, after the wheel install of ../shared/gpu/README.md
set -u
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
TT="python3 benchmarks/train_throughput.py --iterations 1 --repeats 2"
run() { local t=$1; shift; echo "+ $*"; timeout "$t" "$@" 2>&1 | grep -v "Failed to import\|^WARNING" | tail -20; }
case "${1:-A}" in
A)  # issues 3, 4: every method at 16K envs and the rl rows at 4K, one process per row (own peak memory);
    # issue 8: the sharded path on one device; issue 7: run-to-run drift. Most needed first.
    run 75 $TT --tasks hopper --methods gail+simile --num-envs 16384 --out "$OUT/train.json" --append
    run 75 $TT --tasks hopper --methods gail+simile --num-envs 16384 --devices 1 --out "$OUT/train_devices1.json"
    run 130 python3 benchmarks/determinism.py --task hopper --method gail+simile --num-envs 4096 --iterations 5 \
        --runs 3 --out "$OUT/determinism.json"
    for m in rl rl+lstm gail gail+lstm-policy irl irl+simile; do
        run 75 $TT --tasks hopper --methods $m --num-envs 16384 --out "$OUT/train.json" --append
    done
    run 90 $TT --tasks hopper --methods rl rl+lstm --num-envs 4096 --out "$OUT/train.json" --append
    ;;
A2) # the short form of A, for a session with little device time left
    run 75 $TT --tasks hopper --methods gail+simile --num-envs 16384 --out "$OUT/train.json" --append
    run 75 $TT --tasks hopper --methods gail+simile --num-envs 16384 --devices 1 --out "$OUT/train_devices1.json"
    run 70 $TT --tasks hopper --methods rl --num-envs 16384 --out "$OUT/train.json" --append
    run 70 $TT --tasks hopper --methods rl+lstm --num-envs 16384 --out "$OUT/train.json" --append
    run 130 python3 benchmarks/determinism.py --task hopper --method gail+simile --num-envs 4096 --iterations 5 \
        --runs 3 --out "$OUT/determinism.json"
    ;;
A3) # the shortest: issue 8's two rows and issue 7's drift with the MLP (fastest compile)
    run 70 $TT --tasks hopper --methods gail+simile --num-envs 16384 --out "$OUT/train.json" --append
    run 70 $TT --tasks hopper --methods gail+simile --num-envs 16384 --devices 1 --out "$OUT/train_devices1.json"
    run 100 python3 benchmarks/determinism.py --task hopper --method gail --num-envs 4096 --iterations 3 \
        --runs 3 --out "$OUT/determinism.json"
    ;;
A4) # 2026-12-14 (fourth session): what closes issues 4, 7 and 8 first, then issue 3's rl rows, then the
    # gail rows again with the Gauss-Newton Fisher product
    run 70 $TT --tasks hopper --methods gail+simile --num-envs 16384 --out "$OUT/train.json" --append
    run 70 $TT --tasks hopper --methods gail+simile --num-envs 16384 --devices 1 --out "$OUT/train_devices1.json"
    run 100 python3 benchmarks/determinism.py --task hopper --method gail --num-envs 4096 --iterations 3 \
        --runs 3 --out "$OUT/determinism.json"
    for m in irl+simile rl rl+lstm; do
        run 65 $TT --tasks hopper --methods $m --num-envs 16384 --out "$OUT/train.json" --append
    done
    run 80 $TT --tasks hopper --methods rl rl+lstm --num-envs 4096 --out "$OUT/train.json" --append
    for m in gail gail+lstm-policy irl; do
        run 60 $TT --tasks hopper --methods $m --num-envs 16384 --out "$OUT/train.json" --append
    done
    ;;
B)  # issue 3: ant rows and the raw env limits they are read against; the LSTM scan unrolled
    run 90 $TT --tasks hopper --methods rl+lstm gail+simile --num-envs 16384 --lstm-unroll 10 \
        --out "$OUT/train_unroll10.json"
    run 150 python3 benchmarks/env_throughput.py --tasks hopper ant --batch-sizes 4096 16384 --raw \
        --out "$OUT/env_throughput_h100.json"
    run 170 $TT --tasks ant --methods rl rl+lstm --num-envs 4096 16384 --out "$OUT/train_ant_rl.json"
    run 120 $TT --tasks ant --methods gail gail+simile --num-envs 16384 --out "$OUT/train_ant_gail.json"
    ;;
C)  # issue 6: how cost grows with envs (64K), rollout length and LSTM width, hopper
    run 100 python3 benchmarks/env_throughput.py --tasks hopper --batch-sizes 65536 --raw \
        --out "$OUT/env_throughput_h100_64k.json"
    run 120 $TT --tasks hopper --methods gail gail+simile --num-envs 65536 --out "$OUT/train_64k.json"
    for T in 25 100; do
        run 70 $TT --tasks hopper --methods gail+simile --num-envs 16384 --rollout-length $T --out "$OUT/train_T$T.json"
    done
    for H in 50 200; do
        run 70 $TT --tasks hopper --methods gail+simile --num-envs 16384 --hidden-size $H --out "$OUT/train_H$H.json"
    done
    ;;
E)  # issue 5: a MuJoCo expert by TRPO and its demonstrations: bash gpu_batch.sh E TASK ITERATIONS.
    # Resumable: a killed run leaves its checkpoints in $OUT/expert_TASK.tar; carry that file back as
    # experts_in/expert_TASK.tar and the same command resumes it. The expert ends as
    # $OUT/expert_TASK.tar (policy + evaluation.json) and $OUT/TASK.npz (K demonstrations).
    task=${2:-hopper}; iterations=${3:-300}; dir=/tmp/experts/$task; resume=
    mkdir -p /tmp/experts
    if [ -f "experts_in/expert_$task.tar" ]; then tar -xf "experts_in/expert_$task.tar" -C /tmp/experts; resume=--resume; fi
    run 500 python3 -m simile_jax.cli expert --env "$task" --out "$dir" --iterations "$iterations" --eval-every 50 \
        --max-kl 0.02 --eval-episodes 50 $resume
    if [ -f "$dir/policy.json" ]; then  # finished: the policy alone (MJX env states make checkpoints large)
        tar -cf "$OUT/expert_$task.tar" -C /tmp/experts --exclude checkpoints "$task"
        k=$(python3 -c "from simile_jax import methods; print(methods.TASK_DEFAULTS['$task'].num_trajectories)")
        run 120 python3 -m simile_jax.cli demos --env "$task" --expert "$dir" --trajectories "$k" --out "$OUT/$task.npz"
    else
        tar -cf "$OUT/expert_$task.tar" -C /tmp/experts "$task"; ls -la "$OUT"
    fi
    ;;
*) echo "unknown part $1"; exit 2 ;;
esac
