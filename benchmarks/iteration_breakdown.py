"""Where a CPU GAIL iteration goes: ms per iteration with one inner loop at a time cut to 1 step
(cartpole, 100 envs x 50 steps, median of 5 samples of 3 iterations). Prints one line per variant."""
import time, jax, numpy as np
from simile_jax import envs, train, data, assets, methods
env = envs.make("cartpole")
demos, _ = data.train_test_split(data.load_demos(assets.demos_path("cartpole"), task=env))
base = dict(method="gail", num_envs=100, rollout_length=50, num_iterations=3, eval_every=3)
variants = {"default": {}, "cg_iters=1": {"cg_iters": 1}, "value_epochs=1": {"value_epochs": 1},
            "classifier_steps=1": {"classifier_steps": 1}, "backtrack_iters=1": {"backtrack_iters": 1}}
for name, v in variants.items():
    cfg = train.TrainConfig(**base, **v)
    tr = train.make_trainer(cfg, env, demos)
    s0 = jax.jit(tr.init)(jax.random.key(0))
    run = jax.jit(lambda s: jax.lax.scan(lambda c, _: tr.iteration(c), s, None, 3)).lower(s0).compile()
    jax.block_until_ready(run(s0))
    ts = []
    for _ in range(5):
        t0 = time.perf_counter(); jax.block_until_ready(run(s0)); ts.append((time.perf_counter() - t0) / 3)
    print(f"{name:22s} {1000*np.median(ts):6.1f} ms/iter", flush=True)
