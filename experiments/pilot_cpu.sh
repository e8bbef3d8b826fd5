#!/usr/bin/env bash
# Issue 38's reading pilot on the CPU, for when no GPU comes: the protocol's batch (1,024 envs x 50
# steps, about 51,000 env steps an iteration), one seed a run, MuJoCo's C library as the physics
# (--backend mujoco), the GAIL paper's Fisher on a tenth of the envs. Runs go one after another (two
# cores: one run uses both) and each resumes from its checkpoint, so the pilot spans sessions:
#
#   bash experiments/pilot_cpu.sh SECONDS TASK METHOD...
#
# SECONDS bounds the whole call: a run stops after the evaluation block that passes what is left of it,
# checkpointed, and the next call goes on. A run whose evaluation.json exists is done and skipped.
# Results: experiments/results/pilot_cpu/TASK_METHOD ('+' as '-'); its checkpoints are not committed.
# In the env: ENVS=1024 ROLLOUT=50 ITERS=200 EVAL_EVERY=20 SEED=0.
set -u
seconds=$1; task=$2; shift 2
envs=${ENVS:-1024}; rollout=${ROLLOUT:-50}; iters=${ITERS:-200}; every=${EVAL_EVERY:-20}; seed=${SEED:-0}
root=experiments/results/pilot_cpu; demos=experiments/demos/$task.npz
end=$(( $(date +%s) + seconds ))
mkdir -p "$root"
for method in "$@"; do
    dir=$root/${task}_${method//+/-}
    if [ -f "$dir/evaluation.json" ]; then echo "== $dir: done"; continue; fi
    left=$(( end - $(date +%s) - 120 ))  # start-up and the last block's evaluation and save
    if [ "$left" -lt 300 ]; then echo "== $dir: not started, $left s left"; break; fi
    mode=--overwrite
    if ls "$dir/checkpoints" 2>/dev/null | grep -qE '^[0-9]+$'; then mode=--resume; fi

    echo "== $dir: $mode, at most $left s ($(date -u +%FT%TZ))"
    python -m simile_jax.cli train --env "$task" --method "$method" --demos "$demos" --out "$dir" \
        --seeds 1 --seed "$seed" --iterations "$iters" --num-envs "$envs" --rollout-length "$rollout" \
        --eval-every "$every" --fisher-fraction 0.1 --backend mujoco --max-seconds "$left" $mode \
        2>&1 | grep --line-buffered -v "Failed to import" >> "$dir.log"
    echo "   exit ${PIPESTATUS[0]}: $(tail -1 "$dir.log")"
done
