#!/usr/bin/env bash
# Device commands for what benchmarks/ still lacks on the H100, each part one device command of
# under 10 minutes, writing under $OUT as it goes. Every result JSON names the command that made it.
#   bash benchmarks/gpu_batch.sh A     # on the GPU machine, after the wheel install of ../shared/gpu/README.md
# Seen on 2026-12-14: a fresh Python process there takes about 140 s to give one training row
# (start-up, env construction, compile, a warm-up iteration), so rows share a process where their
# peak memory need not be told apart (the JSON's peak is the process's peak so far).
set -u
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
# tars of runs that span device calls and sessions (EX, PI): tracked, so commit them after each call
STATE=${STATE:-experiments/gpu_state}
TT="python3 benchmarks/train_throughput.py --iterations 1 --repeats 2"
# each output line stamped with the time it came (to see where a process's start-up goes), kept in
# $RUNLOG and, as it comes, in $OUT/ under the same name: a device command cut off at its limit still
# brings back how far it got
RUNLOG=${RUNLOG:-/tmp/run.log}; LAUNCH=${LAUNCH:-}
run() { local t=$1 log=$OUT/$(basename "$RUNLOG"); shift; echo "$(date +%T) + $*" | tee -a "$log"
        timeout "$t" "$@" 2>&1 | grep --line-buffered -v "Failed to import\|^WARNING" \
        | while IFS= read -r line; do echo "$(date +%T) $line"; done | tee "$RUNLOG" | tee -a "$log" | tail -20; }
# one call of a MuJoCo grid's `reproduce` (issue 39): grid_call DIR FOLDER TASK "METHODS" SECONDS [ARGS...]
# runs TASK x METHODS into $GRID_TMP/DIR (GRID_TMP=/tmp; first copied from experiments/results/FOLDER and
# the DIR_*_checkpoint.tar of $STATE when it is absent) until SECONDS, then leaves $OUT/DIR_results.tar
# (the folder as FOLDER, without checkpoints, policies or TensorBoard) and $OUT/DIR_TASK_METHOD_checkpoint.tar
# (an unfinished run's latest checkpoint and its calls.json; '+' as '-'). ARGS go to `reproduce`; $LAUNCH
# prefixes it. tests/test_gpu_batch.py runs it with a stand-in for `python3`.
GRID_TMP=${GRID_TMP:-/tmp}
grid_call() {
    local dir=$1 folder=$2 task=$3 methods=$4 seconds=$5; shift 5
    if [ ! -d "$GRID_TMP/$dir" ] && [ -f "experiments/results/$folder/index.json" ]; then
        cp -r "experiments/results/$folder" "$GRID_TMP/$dir"
        for f in "$STATE/${dir}"_*_checkpoint.tar; do [ -f "$f" ] && tar -xf "$f" -C "$GRID_TMP"; done
        echo "copied experiments/results/$folder and the ${dir}_*_checkpoint.tar of $STATE into $GRID_TMP/$dir"
    fi
    if [ "$task" = humanoid ] && [ ! -f experiments/demos/humanoid.npz ]; then  # 194 MB, not in git
        run 400 $LAUNCH python3 -m simile_jax.cli demos --env humanoid --expert simile_jax/assets/experts/humanoid \
            --trajectories 240 --out experiments/demos/humanoid.npz
    fi
    # shellcheck disable=SC2086
    run $((seconds + 120)) $LAUNCH python3 -m simile_jax.cli reproduce --tasks "$task" --methods $methods \
        --demos-dir experiments/demos --out "$GRID_TMP/$dir" --max-seconds "$seconds" "$@"
    mkdir -p "$GRID_TMP/$dir"
    cp "$RUNLOG" "$GRID_TMP/$dir/reproduce_${task}_$(echo $methods | tr ' +' '_-')_$(date +%H%M%S).log"
    tar -cf "$OUT/${dir}_results.tar" -C "$GRID_TMP" --exclude checkpoints --exclude policies --exclude tensorboard \
        --transform "s,^$dir,$folder," "$dir"
    for method in $methods; do  # an unfinished run's latest checkpoint (a finished one's is not needed)
        grep -q "\"path\": \"$task/$method\"" "$GRID_TMP/$dir/index.json" 2>/dev/null && continue
        local ck=$dir/$task/$method/checkpoints last
        last=$(ls "$GRID_TMP/$ck" 2>/dev/null | grep -E '^[0-9]+$' | sort -n | tail -1)
        # with calls.json beside it: every call's iterations and seconds (checkpoint.write_calls)
        if [ -n "$last" ]; then tar -cf "$OUT/${dir}_${task}_${method//+/-}_checkpoint.tar" -C "$GRID_TMP" "$ck/$last" \
            $( [ -f "$GRID_TMP/$ck/calls.json" ] && echo "$ck/calls.json" ); fi
    done
}
# each of N processes' share of the GPU's memory: GPU_SHARE (default 0.9, this call's share) divided by N
mem_fraction() { python3 -c "print(round(${GPU_SHARE:-0.9} / $1, 3))"; }
case "${1:-A}" in
A)  # issues 3, 4, 6: every method at 16K hopper envs with the Gauss-Newton Fisher product, one process
    run 420 $TT --tasks hopper --methods rl rl+lstm gail gail+lstm-policy irl irl+simile --num-envs 16384 \
        --out "$OUT/train_16k.json"
    run 150 $TT --tasks hopper --methods rl+lstm gail+simile --num-envs 16384 --lstm-unroll 10 \
        --out "$OUT/train_unroll10.json"
    ;;
A3) # issues 3, 4 alone (when device time is short): the rows they still lack, one process
    run 330 $TT --tasks hopper --methods rl rl+lstm irl+simile --num-envs 16384 --out "$OUT/train_16k.json"
    ;;
B)  # issues 3, 6: ant rows and the raw env limits they are read against
    run 250 python3 benchmarks/env_throughput.py --tasks hopper ant --batch-sizes 4096 16384 --raw \
        --out "$OUT/env_throughput_h100.json"
    run 300 $TT --tasks ant --methods rl rl+lstm gail gail+simile --num-envs 16384 --out "$OUT/train_ant.json"
    ;;
C)  # issue 6: how cost grows with the number of envs (64K)
    run 200 python3 benchmarks/env_throughput.py --tasks hopper --batch-sizes 65536 --raw \
        --out "$OUT/env_throughput_h100_64k.json"
    run 300 $TT --tasks hopper --methods gail gail+simile --num-envs 65536 --out "$OUT/train_64k.json"
    ;;
C2) # issue 6: how cost grows with the rollout length and the LSTM width
    for T in 25 100; do
        run 140 $TT --tasks hopper --methods gail+simile --num-envs 16384 --rollout-length $T --out "$OUT/train_T$T.json"
    done
    for H in 50 200; do
        run 140 $TT --tasks hopper --methods gail+simile --num-envs 16384 --hidden-size $H --out "$OUT/train_H$H.json"
    done
    ;;
F)  # issues 3, 4, 6: the Fisher on a tenth of the envs (TrainConfig.fisher_fraction) against the full
    # batch, in one process, at 16K ant envs (where the LSTM's cost weighs most: 35% at full Fisher)
    run 560 $TT --tasks ant --methods rl rl+lstm gail gail+simile --num-envs 16384 --fisher-fraction 1 0.1 \
        --out "$OUT/train_ant_fisher.json"
    ;;
F2) # the same at 16K hopper envs
    run 560 $TT --tasks hopper --methods rl rl+lstm gail gail+simile --num-envs 16384 --fisher-fraction 1 0.1 \
        --out "$OUT/train_hopper_fisher.json"
    ;;
F1) # F's LSTM-against-MLP pair at both Fisher settings, one process (~330 s)
    run 400 $TT --tasks ant --methods rl rl+lstm --num-envs 16384 --fisher-fraction 1 0.1 --out "$OUT/train_ant_fisher.json"
    ;;
F0) # F's LSTM-against-MLP pair alone, at a tenth (when device time is short; ~220 s)
    run 300 $TT --tasks ant --methods rl rl+lstm --num-envs 16384 --fisher-fraction 0.1 --out "$OUT/train_ant_fisher01.json"
    ;;
G)  # issue 3 after the line search's single replay (commit 3021191): the LSTM policy against the MLP at
    # 16K envs with the Fisher on a tenth, ant and hopper, and the LSTM's scan unrolled by 4 (~330 s)
    run 450 $TT --tasks ant hopper --methods rl rl+lstm --num-envs 16384 --fisher-fraction 0.1 --lstm-unroll 1 4 \
        --out "$OUT/train_16k_fisher01.json"
    ;;
G0) # G without the unrolled rows (when device time is short; ~300 s)
    run 360 $TT --tasks ant hopper --methods rl rl+lstm --num-envs 16384 --fisher-fraction 0.1 \
        --out "$OUT/train_16k_fisher01.json"
    ;;
M)  # issue 3: MLP and LSTM policies (TRPO on the true reward) at 4K and 16K envs, Fisher on a tenth, for
    # the MJX tasks given, in one process: bash gpu_batch.sh M TASK... (two tasks fill one command:
    # 8 rows, ~140 s of start-up, then ~30-45 s a row). ant's pair at 16K is F0's.
    shift; tasks="$*"
    run 470 $TT --tasks $tasks --methods rl rl+lstm --num-envs 4096 16384 --fisher-fraction 0.1 \
        --out "$OUT/train_mjx_${tasks// /-}.json"
    ;;
V)  # issues 3, 6: the raw and wrapped env limits of the MJX tasks given, at 4K and 16K envs, which
    # M's rows are read against: bash gpu_batch.sh V TASK...
    shift; tasks="$*"
    run 200 python3 benchmarks/env_throughput.py --tasks $tasks --batch-sizes 4096 16384 --raw \
        --out "$OUT/env_throughput_mjx_${tasks// /-}.json"
    ;;
K)  # issue 3: where the LSTM's extra time on ant goes: rl against rl+lstm at 16K envs, Fisher on a tenth,
    # with 10 and 1 conjugate-gradient iterations (the Fisher products' share of it; ~260 s)
    run 330 $TT --tasks ant --methods rl rl+lstm --num-envs 16384 --fisher-fraction 0.1 --cg-iters 10 1 \
        --out "$OUT/train_ant_16k_cg.json"
    ;;
X)  # issue 3: the lead for the LSTM's remaining extra time on ant (launch latency of the CG's sequential
    # LSTM steps): F0's pair with XLA's default command buffers, then with WHILE and CONDITIONAL loops
    # captured as CUDA graphs too (the result files record XLA_FLAGS), one process each (~450 s)
    run 280 $TT --tasks ant --methods rl rl+lstm --num-envs 16384 --fisher-fraction 0.1 \
        --out "$OUT/train_ant_16k_fisher01_xla_default.json"
    XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL" \
        run 280 $TT --tasks ant --methods rl rl+lstm --num-envs 16384 --fisher-fraction 0.1 \
        --out "$OUT/train_ant_16k_fisher01_xla_while_graphs.json"
    ;;
S)  # issue 9: GAIL+SIMILE on ant and humanoid at 4,096 envs per device over 1, 2, 4 (8) GPUs, Fisher on a
    # tenth, one process (on a kind with several GPUs; on one GPU it gives the one-device rows)
    run 560 python3 benchmarks/scaling.py --tasks ant humanoid --methods gail+simile --envs-per-device 4096 \
        --out "$OUT/scaling.json"
    ;;
P)  # issue 3: the LSTM's extra time on ant, stage by stage, from a GPU trace (profile_iteration.py turns
    # XLA's command buffers off so that kernels keep their HLO names; ~280 s)
    run 290 python3 benchmarks/profile_iteration.py --task ant --methods rl rl+lstm --num-envs 16384 \
        --fisher-fractions 0.1 --iterations 1 --calls 2 --out "$OUT/profile_iteration_h100_ant_16k.json"
    ;;
H)  # issue 6: our side of the Hopper comparison with imitation, on the GPU (demos carried in
    # experiments/demos/hopper.npz), one method per command: bash gpu_batch.sh H [METHOD] (default
    # gail+simile; gail ran on 2026-12-17). Capped at 150 training seconds; time to 90% or never.
    # ('+' becomes '-' in the file name: the device tool returns only names of letters, digits, . _ -)
    # On 2026-12-17 one method took ~350 s: 43 s compile, 150 s training, 158 s of evaluations every 10.
    method=${2:-gail+simile}
    run 540 python3 benchmarks/vs_imitation.py --task hopper --demos experiments/demos/hopper.npz --sides ours \
        --methods "$method" --eval-every 10 --max-seconds 150 --verbose --out "$OUT/vs_imitation_hopper_gpu_${method//+/-}.json"
    ;;
L)  # issue 5: the discriminator learning rate of GAIL+SIMILE on hopper with the GPU's batches
    # (experiments/results/hopper_classifier_lr_cpu had 64 envs): 2 rates x 3 seeds in one program,
    # at STEPS discriminator steps per iteration: bash gpu_batch.sh L [STEPS] (default 5; try 1 too).
    steps=${2:-5}
    run 560 python3 experiments/sweep.py --task hopper --demos experiments/demos/hopper.npz --method gail+simile \
        --param classifier_lr --values 1e-4 1e-3 --seeds 3 --num-envs 1024 --num-iterations 200 --eval-every 25 \
        --set classifier_steps="$steps" --out "$OUT/hopper_gail_simile_lr_steps$steps"
    ;;
N)  # issue 39: the grid's batch: what a training iteration of 3 seeds vmapped costs at 1,024 and 4,096 envs
    # x 50 steps on hopper (GAIL, GAIL+SIMILE, IRL+SIMILE; Fisher on a tenth, as [full]), evaluations
    # not counted (the pilot's logs give those), one process (~4 min of compiles)
    run 540 $TT --tasks hopper --methods gail gail+simile irl+simile --num-envs 1024 4096 --seeds 3 \
        --fisher-fraction 0.1 --out "$OUT/train_hopper_3seeds.json"
    ;;
R)  # issue 39: one (task, method) of the MuJoCo grid ([full] of experiments/table1.toml, 3 seeds vmapped
    # in one program): bash gpu_batch.sh R TASK "METHOD ..." [SECONDS] (default hopper gail+simile 450),
    # the methods one after another in one process (no second start-up).
    # Stops after the evaluation block that passes SECONDS, checkpointed under /tmp/grid without the
    # env states (--checkpoint-without-envs: the MJX env states are 56 MiB at hopper's 3 x 4,096 envs,
    # too large for $OUT; a step without them is 2.5 MiB, benchmarks/results/env_state_size_cpu.json).
    # Two files come back: $OUT/grid_results.tar (the whole results folder so far as table1_gpu/, every
    # run's, without checkpoints, policies or TensorBoard) and $OUT/grid_TASK_METHOD_checkpoint.tar (this
    # run's latest checkpoint step and its calls.json; '+' as '-'). Nothing needs carrying: after the
    # call, `tar -xf grid_results.tar -C experiments/results` and put the checkpoint tar in
    # experiments/gpu_state/, and commit both (the tar leaves once its run is finished). A machine
    # without /tmp/grid starts from experiments/results/table1_gpu/ and the grid_*_checkpoint.tar there;
    # on the same warm machine the same command goes on from /tmp/grid. Humanoid's demonstrations
    # (194 MB) are not in the repo: grid_call makes experiments/demos/humanoid.npz there first
    # (experiments/demos/README.md), which the call's S does not count.
    task=${2:-hopper}; methods=${3:-gail+simile}; seconds=${4:-450}  # METHOD may be several: "gail gail+simile"
    grid_call grid table1_gpu "$task" "$methods" "$seconds" --checkpoint-without-envs
    ls -l "$OUT"
    ;;
RC) # issue 39: R on the GPU and, beside it, another grid program on this machine's CPUs with MuJoCo's C
    # library (JAX on the CPU, cores 2 and up; the GPU's program keeps cores 0-1): bash gpu_batch.sh RC
    # TASK "METHODS" CTASK "CMETHODS" [SECONDS]. The C half runs in /tmp/gridc, from and back to
    # experiments/results/table1_gpuhost_mujoco (checkpoints with their env states, a few MB:
    # gridc_*_checkpoint.tar in $STATE), its lines in $OUT/runc.log; commit both halves' tars as R's.
    # Each half stops after the block that passes S, so S plus the slower half's block and start-up
    # (about 150 s) must fit the command's limit.
    task=${2:-hopper}; methods=${3:-gail+simile}; ctask=${4:-halfcheetah}; cmethods=${5:-gail}; seconds=${6:-380}
    pin=; [ "$(nproc)" -ge 4 ] && pin="taskset -c 2-$(( $(nproc) - 1 ))"
    ( export JAX_PLATFORMS=cpu; RUNLOG=/tmp/runc.log LAUNCH=$pin \
      grid_call gridc table1_gpuhost_mujoco "$ctask" "$cmethods" "$seconds" --backend mujoco ) > /dev/null 2>&1 &
    cpu_half=$!
    grid_call grid table1_gpu "$task" "$methods" "$seconds" --checkpoint-without-envs
    wait $cpu_half
    tail -5 "$OUT/runc.log"
    ls -l "$OUT"
    ;;
E)  # issue 5: a MuJoCo expert by TRPO: bash gpu_batch.sh E TASK SECONDS [ENVS] [ROLLOUT].
    # Trains toward 5,000 iterations of ENVS (4,096) x ROLLOUT (20) steps and stops after the 100-iteration
    # block that passes SECONDS of training (compile included); the policy, its 50-episode evaluation
    # and the log come back as $OUT/expert_TASK.tar (demonstrations are sampled off the GPU from it).
    # The same command on the same warm machine resumes from /tmp/experts/TASK/checkpoints (the MJX
    # env states make them too large for $OUT).
    task=${2:-hopper}; seconds=${3:-400}; envs=${4:-4096}; rollout=${5:-20}; dir=/tmp/experts/$task; resume=
    mkdir -p /tmp/experts
    if compgen -G "$dir/checkpoints/[0-9]*" > /dev/null; then resume=--resume; fi
    run $((seconds + 150)) python3 -m simile_jax.cli expert --env "$task" --out "$dir" --iterations 5000 \
        --num-envs "$envs" --rollout-length "$rollout" --eval-every 100 --checkpoint-every 1000 --max-kl 0.02 \
        --eval-episodes 50 --max-seconds "$seconds" $resume
    cp /tmp/run.log "$dir/expert_$(date +%H%M%S).log"
    tar -cf "$OUT/expert_$task.tar" -C /tmp/experts --exclude checkpoints "$task"
    ;;
EX) # issue 37: MuJoCo experts by TRPO, several at once on one GPU (one process each; a batched MJX step
    # leaves most of the GPU idle): bash gpu_batch.sh EX SECONDS TASK... [ENVS=4096 ROLLOUT=20 in the env]
    # Each trains toward 5,000 iterations and stops after the 100-iteration block that passes SECONDS
    # (compile included). Checkpoints leave the env states out (--checkpoint-without-envs), so they are
    # small: $OUT/expert_TASK.tar holds the expert, its log and its latest checkpoint. A
    # experiments/gpu_state/expert_TASK.tar (a previous call's, copied there) is resumed from: commit
    # the tars there after each call, since a session's checkout does not outlive it (two sessions'
    # partial experts were lost from the untracked .gpu_state/ of 2026-12-22).
    # The timeout (SECONDS + 170) must hold start-up, compile and the final 50-episode evaluation:
    # humanoid's compile takes 118 s, and its EX 400 was killed in that evaluation before it saved the
    # expert (2026-12-24), so humanoid takes SECONDS <= 300. A run killed so keeps its checkpoint in the
    # tar: `simile-jax expert ... --resume --no-training` saves the expert from it on any machine.
    shift; seconds=$1; shift; envs=${ENVS:-4096}; rollout=${ROLLOUT:-20}; n=$#
    mkdir -p /tmp/experts
    nvidia-smi --query-gpu=utilization.gpu,memory.used --format=csv,noheader -l 10 > "$OUT/gpu_util.csv" 2>&1 &
    smi=$!; pids=()
    for task in "$@"; do
        dir=/tmp/experts/$task; resume=
        if [ -f "$STATE/expert_$task.tar" ] && [ ! -d "$dir" ]; then tar -xf "$STATE/expert_$task.tar" -C /tmp/experts; fi
        if compgen -G "$dir/checkpoints/[0-9]*" > /dev/null; then resume=--resume
        else rm -rf "$dir"; fi  # a warm machine keeps /tmp: a folder without a checkpoint holds only logs
        ( XLA_PYTHON_CLIENT_MEM_FRACTION=$(mem_fraction "$n") timeout $((seconds + 170)) \
            python3 -m simile_jax.cli expert --env "$task" --out "$dir" --iterations 5000 --num-envs "$envs" \
            --rollout-length "$rollout" --eval-every 100 --checkpoint-every 1 --max-kl 0.02 --eval-episodes 50 \
            --checkpoint-without-envs --max-seconds "$seconds" $resume 2>&1 | grep --line-buffered -v "Failed to import" \
            | while IFS= read -r line; do echo "$(date +%T) $line"; done > "/tmp/expert_$task.log"
          mkdir -p "$dir"; cp "/tmp/expert_$task.log" "$dir/expert_$(date +%H%M%S).log"
          older=$(ls "$dir/checkpoints" 2>/dev/null | grep -E '^[0-9]+$' | sort -n | head -n -1)
          tar -cf "$OUT/expert_$task.tar" -C /tmp/experts $(for s in $older; do echo "--exclude=$task/checkpoints/$s"; done) \
              "$task" ) &
        pids+=($!)
    done
    wait "${pids[@]}"; kill $smi; for task in "$@"; do echo "== $task"; tail -4 "/tmp/expert_$task.log"; done
    ;;
PI) # issue 38: the pilot of SIMILE's readings on MuJoCo at the protocol's batch, several runs at once on one
    # GPU, each (TASK, METHOD) its own process with 3 seeds vmapped, memory split as EX's:
    #   bash benchmarks/gpu_batch.sh PI SECONDS TASK METHOD...
    # (in the env: ENVS=1024 ROLLOUT=50 ITERS=200 SEEDS=3 EVAL_EVERY=20 FISHER=0.1 MARGIN=200
    # DEMOS_DIR=experiments/demos; EXTRA adds train options to every run and SUFFIX to its name, e.g.
    # EXTRA="--classifier-window 5" SUFFIX=-window5). The task's defaults otherwise (classifier_lr 1e-4 on MuJoCo), the
    # Fisher on a tenth of the envs as the grid's [full]. SECONDS is the whole call's: each run stops after
    # the evaluation block that passes SECONDS - MARGIN of training (start-up before it; MARGIN covers
    # one more block, the save and the tar), checkpointed, and a hard timeout at SECONDS - 20 ends what is
    # left (its last checkpoint stays). Checkpoints leave the env states out (--checkpoint-without-envs).
    # $OUT/pilot_TASK_METHOD.tar ('+' as '-') holds the run's folder: its logs and checkpoints and, once
    # ITERS are done, evaluation.json, metrics.csv, the curve and the policies. At most 7 methods a call
    # (8 files come back, gpu_util.csv the eighth). To go on in a later call, copy the tars into
    # experiments/gpu_state/ and commit them: a run is unpacked from there, resumed from its last
    # checkpoint, and not run again once its evaluation.json exists (its tar comes back as it was).
    # Two PI calls side by side (e.g. a W = 5 variant beside today's reading) split the GPU's memory
    # with GPU_SHARE (default 0.9, the share of one call, divided among its methods): GPU_SHARE=0.45 each,
    # and OUT apart for the second, whose files are then copied into $OUT (NOTES, the queue).
    shift; seconds=$1; task=$2; shift 2; n=$#
    envs=${ENVS:-1024}; rollout=${ROLLOUT:-50}; iters=${ITERS:-200}; seeds=${SEEDS:-3}; every=${EVAL_EVERY:-20}
    fisher=${FISHER:-0.1}; margin=${MARGIN:-200}; demos=${DEMOS_DIR:-experiments/demos}/$task.npz
    extra=${EXTRA:-}; suffix=${SUFFIX:-}
    budget=$((seconds - margin))
    if [ "$n" -lt 1 ] || [ "$n" -gt 7 ]; then echo "PI: give 1 to 7 methods (8 files come back), got $n"; exit 2; fi
    if [ "$budget" -lt 30 ]; then echo "PI: SECONDS ($seconds) must exceed MARGIN ($margin) by 30 or more"; exit 2; fi
    if [ ! -f "$demos" ]; then echo "PI: no demonstrations at $demos"; exit 2; fi
    mkdir -p /tmp/pilot
    nvidia-smi --query-gpu=utilization.gpu,memory.used --format=csv,noheader -l 10 > "$OUT/gpu_util.csv" 2>&1 &
    smi=$!; pids=()
    for method in "$@"; do
        name=${task}_${method//+/-}$suffix; dir=/tmp/pilot/$name; resume=--overwrite
        if [ -f "$STATE/pilot_$name.tar" ] && [ ! -d "$dir" ]; then tar -xf "$STATE/pilot_$name.tar" -C /tmp/pilot; fi
        if [ -f "$dir/evaluation.json" ]; then
            echo "== $name: finished earlier, not run"; tar -cf "$OUT/pilot_$name.tar" -C /tmp/pilot "$name"; continue
        fi
        if ls "$dir/checkpoints" 2>/dev/null | grep -qE '^[0-9]+$'; then resume=--resume; fi
        ( export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_MEM_FRACTION=$(mem_fraction "$n")
          timeout $((seconds - 20)) python3 -m simile_jax.cli train --env "$task" --method "$method" --seeds "$seeds" --demos "$demos" \
            --out "$dir" --iterations "$iters" --num-envs "$envs" --rollout-length "$rollout" --eval-every "$every" \
            --fisher-fraction "$fisher" --checkpoint-without-envs --max-seconds "$budget" $resume $extra 2>&1 \
            | grep --line-buffered -v "Failed to import" | while IFS= read -r line; do echo "$(date +%T) $line"; done \
            > "/tmp/pilot_$name.log"
          mkdir -p "$dir"; cp "/tmp/pilot_$name.log" "$dir/train_$(date +%H%M%S).log"
          # the latest checkpoint step alone (a resume reads only that one): half the size; no tensorboard/
          # (a resume writes it again from the checkpoint's metrics): a fifth less. The working tree and
          # .whl travel to the GPU together under 64 MiB, so these tars must stay small.
          older=$(ls "$dir/checkpoints" 2>/dev/null | grep -E '^[0-9]+$' | sort -n | head -n -1)
          tar -cf "$OUT/pilot_$name.tar" -C /tmp/pilot --exclude="$name/tensorboard" \
              $(for s in $older; do echo "--exclude=$name/checkpoints/$s"; done) "$name" ) &
        pids+=($!)
    done
    [ ${#pids[@]} -gt 0 ] && wait "${pids[@]}"; kill $smi 2>/dev/null
    for method in "$@"; do name=${task}_${method//+/-}$suffix; echo "== $name"; tail -3 "/tmp/pilot_$name.log" 2>/dev/null; done
    ls -l "$OUT"
    ;;
*) echo "unknown part $1"; exit 2 ;;
esac
