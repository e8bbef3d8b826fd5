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
# Results: experiments/results/pilot_cpu/TASK_METHOD ('+' as '-'); its checkpoints are not committed,
# so an unfinished run's latest checkpoint goes to experiments/gpu_state/pilot_cpu_TASK_METHOD.tar
# (commit it: the next session's call unpacks it and resumes).
# In the env: ENVS=1024 ROLLOUT=50 ITERS=200 EVAL_EVERY=20 SEED=0; EXTRA adds train options to every
# run and SUFFIX to its name, e.g. EXTRA="--classifier-window 5" SUFFIX=-window5; ROOT another results
# folder (e.g. experiments/results/pilot_cpu_new_expert, its tars then named after it).
set -u
seconds=$1; task=$2; shift 2
envs=${ENVS:-1024}; rollout=${ROLLOUT:-50}; iters=${ITERS:-200}; every=${EVAL_EVERY:-20}; seed=${SEED:-0}
extra=${EXTRA:-}; suffix=${SUFFIX:-}
root=${ROOT:-experiments/results/pilot_cpu}; demos=experiments/demos/$task.npz; state=experiments/gpu_state
end=$(( $(date +%s) + seconds ))
mkdir -p "$root"
for method in "$@"; do
    name=${task}_${method//+/-}$suffix; dir=$root/$name; tar=$state/$(basename "$root")_$name.tar
    if [ -f "$dir/evaluation.json" ]; then echo "== $dir: done"; continue; fi
    if [ -f "$tar" ] && ! ls "$dir/checkpoints" 2>/dev/null | grep -qE '^[0-9]+$'; then
        mkdir -p "$dir"; tar -xf "$tar" -C "$dir"; fi
    left=$(( end - $(date +%s) - 120 ))  # start-up and the last block's evaluation and save
    if [ "$left" -lt 300 ]; then echo "== $dir: not started, $left s left"; break; fi
    mode=--overwrite
    if ls "$dir/checkpoints" 2>/dev/null | grep -qE '^[0-9]+$'; then mode=--resume; fi
    echo "== $dir: $mode, at most $left s ($(date -u +%FT%TZ))"
    python -m simile_jax.cli train --env "$task" --method "$method" --demos "$demos" --out "$dir" \
        --seeds 1 --seed "$seed" --iterations "$iters" --num-envs "$envs" --rollout-length "$rollout" \
        --eval-every "$every" --fisher-fraction 0.1 --backend mujoco --max-seconds "$left" $mode $extra \
        2>&1 | grep --line-buffered -v "Failed to import" >> "$dir.log"
    echo "   exit ${PIPESTATUS[0]}: $(tail -1 "$dir.log")"
    latest=$(ls "$dir/checkpoints" 2>/dev/null | grep -E '^[0-9]+$' | sort -n | tail -1)
    if [ -f "$dir/evaluation.json" ]; then rm -f "$tar"
    elif [ -n "$latest" ]; then mkdir -p "$state"; tar -cf "$tar" -C "$dir" "checkpoints/$latest" checkpoints/calls.json; fi
done
