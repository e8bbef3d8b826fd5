"""HumanCompatibleAI `imitation`'s GAIL from our demonstration files (the other side of `vs_imitation.py`).

    /tmp/imitation-venv/bin/python benchmarks/imitation_gail.py --generator trpo --out /tmp/trpo.json
    /tmp/imitation-venv/bin/python benchmarks/imitation_gail.py --env-id Hopper-v4 --episode-length 1000 \
        --demos hopper.npz --steps-per-round 3200 --generator trpo

Runs in a virtual environment of its own (imitation 1.0.1 pins gymnasium 0.29 and
stable-baselines3 2.2.1; `vs_imitation.ensure_venv` builds it), so it must not import
`simile_jax`: the demo file (`docs/demos-format.md`) is read with numpy alone.

Task: gymnasium `--env-id` with `max_episode_steps=--episode-length`, by default `CartPole-v1` with
200 (our `cartpole`, expert return 200); `Hopper-v4` with 1000 is our `hopper` (the same model,
observation and reward; gymnasium's integrates with RK4 and 100 solver iterations, Brax's MJX model
with Euler and 4). `--num-envs` copies in a `DummyVecEnv` (one process). Generators:

- `ppo`: imitation's own defaults (`imitation.scripts.train_adversarial`, no named config):
  PPO (sb3 defaults: lr 3e-4, 10 epochs of minibatches of 64, gamma 0.99, GAE lambda 0.95,
  2,048 steps per round over the envs) with `FeedForward32Policy` (2x32 tanh, heads on a shared
  trunk); `BasicRewardNet` (2x32 ReLU, running-norm input) as the discriminator, 4 Adam updates
  (lr 1e-3) of 1,024 expert + 1,024 generator samples per round, replay buffer = one round.
- `trpo`: sb3-contrib's TRPO set to our algorithm's settings (`simile_jax.train.TrainConfig`):
  max KL 0.01, gamma 0.99, GAE lambda 0.97, 10 CG iterations, damping 0.1, 10 line-search steps
  with shrink 0.8, `--steps-per-round` (default 5,000: 8 envs x 625 = our CartPole's 100 x 50), value net fitted by
  Adam lr 1e-3 for 5 epochs of 4 minibatches; 2x100 tanh policy and value nets (separate);
  discriminator 2x100 tanh with running-norm input, 5 AdamW updates (lr 1e-3, weight decay 1e-4)
  per round on all the expert transitions (2,000 from 10 CartPole trajectories; at most one round's
  steps, sampled, where there are more) against as many generator samples of that round.

`--clip-expert-actions` clips the demonstrations' actions to the env's action space (Box spaces):
sb3 clips the generator's actions before the env, and imitation's discriminator reads the actions
the env was given, so without it the expert's out-of-range actions (most hopper steps have one)
tell it apart from the generator's.

Every `--eval-every-steps` training env steps the policy's true return is measured over
`--eval-episodes` fresh episodes, sampling actions (as ours does), on a separate evaluation
vec env. Training seconds are the generator's and discriminator's updates (env steps included),
evaluation excluded; setup (imports, env and model construction) is reported apart.

The pure helpers at the top (`demo_arrays`, `first_crossing`) import only numpy, so the
project's tests and `vs_imitation.py` use them without the venv.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import platform
import sys
import time
import zipfile

import numpy as np

# ---------------------------------------------------------------------------------------------
# Pure helpers (numpy only)


def read_demo_file(path: str) -> dict:
    """The arrays and metadata of a demo file (`docs/demos-format.md`), numpy only, no pickle.

    Returns ``{"obs" [K, T_max, O], "actions" [K, T_max], "lengths" [K], "returns" [K], "metadata"}``.
    """
    try:
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: np.asarray(f[k]) for k in f.files}
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        raise ValueError(f"{path}: not a readable demo file ({e})") from e
    missing = {"obs", "actions", "lengths", "metadata_json"} - set(arrays)
    if missing:
        raise ValueError(f"{path}: demo file lacks {sorted(missing)}")
    meta = json.loads(arrays.pop("metadata_json").astype(np.uint8).tobytes().decode("utf-8"))
    arrays["metadata"] = meta
    return arrays


def demo_arrays(demos: dict, indices=None) -> list[dict]:
    """Trajectories of `demos` (from `read_demo_file`) as plain arrays for `imitation.data.types.Trajectory`.

    Each is ``{"obs" [L + 1, O] float32, "acts" [L], "terminal": bool}`` for trajectory k of length
    L = lengths[k]. Our files do not store the observation after the last action; it is filled with
    a copy of the last observation (the discriminators here do not read next states: imitation's
    `BasicRewardNet` uses state and action only). `terminal` is True: every stored trajectory is a
    whole episode (imitation counts an episode cut by the time limit as ended too).
    """
    obs, actions, lengths = np.asarray(demos["obs"]), np.asarray(demos["actions"]), np.asarray(demos["lengths"])
    ks = range(len(lengths)) if indices is None else [int(k) for k in indices]
    out = []
    for k in ks:
        n = int(lengths[k])
        if not 1 <= n <= obs.shape[1]:
            raise ValueError(f"trajectory {k}: length {n} outside 1..{obs.shape[1]}")
        o = np.asarray(obs[k, :n], np.float32)
        out.append({"obs": np.concatenate([o, o[-1:]], axis=0), "acts": np.asarray(actions[k, :n]),
                    "terminal": True})
    return out


def normalized(returns, expert_score: float, random_score: float) -> np.ndarray:
    """(r - random) / (expert - random), as `simile_jax.train.normalized_score`."""
    return (np.asarray(returns, np.float64) - random_score) / (expert_score - random_score)


def first_crossing(returns, env_steps, seconds, expert_score: float, random_score: float,
                   fraction: float = 0.9) -> dict | None:
    """The first evaluation whose normalised mean return reaches `fraction`, or None if none does.

    `returns`, `env_steps`, `seconds`: one entry per evaluation, in order (the mean true return,
    the training env steps and the training seconds done when it was measured). Returns
    ``{"evaluation": index, "env_steps": ..., "seconds": ..., "return": ...}``.
    """
    returns = np.asarray(returns, np.float64)
    if not (len(returns) == len(env_steps) == len(seconds)):
        raise ValueError(f"lengths differ: {len(returns)} returns, {len(env_steps)} steps, {len(seconds)} seconds")
    reached = np.flatnonzero(normalized(returns, expert_score, random_score) >= fraction)
    if reached.size == 0:
        return None
    i = int(reached[0])
    return {"evaluation": i, "env_steps": int(env_steps[i]), "seconds": float(seconds[i]), "return": float(returns[i])}


def level_crossing(returns, env_steps, seconds, expert_score: float, random_score: float, fraction: float = 0.9,
                   consecutive: int = 3) -> dict | None:
    """The first run of `consecutive` evaluations in a row whose normalised mean return is at or above
    `fraction`, or None if there is none: a level reached, not one lucky evaluation.

    Arguments as `first_crossing`. Returns the run's first evaluation (``evaluation``, ``env_steps``,
    ``seconds``, ``return``: where the level starts) and, under ``confirmed``, its last one
    (``evaluation``, ``env_steps``, ``seconds``: when the level is known to hold).
    """
    returns = np.asarray(returns, np.float64)
    if not (len(returns) == len(env_steps) == len(seconds)):
        raise ValueError(f"lengths differ: {len(returns)} returns, {len(env_steps)} steps, {len(seconds)} seconds")
    if consecutive < 1:
        raise ValueError(f"consecutive must be >= 1, got {consecutive}")
    above = normalized(returns, expert_score, random_score) >= fraction
    run = 0
    for i, ok in enumerate(above):
        run = run + 1 if ok else 0
        if run == consecutive:
            j = i - consecutive + 1
            return {"evaluation": j, "env_steps": int(env_steps[j]), "seconds": float(seconds[j]),
                    "return": float(returns[j]), "consecutive": consecutive,
                    "confirmed": {"evaluation": i, "env_steps": int(env_steps[i]), "seconds": float(seconds[i])}}
    return None


def clip_actions(trajectories: list[dict], low, high) -> list[dict]:
    """`demo_arrays` trajectories with their actions clipped to `[low, high]` (what a Box action space's
    env applies, and what sb3 sends it: their generator's recorded actions are clipped, the expert's were not)."""
    return [{**t, "acts": np.clip(t["acts"], low, high).astype(t["acts"].dtype)} for t in trajectories]


def package_versions(names=("torch", "imitation", "stable-baselines3", "sb3-contrib", "gymnasium", "mujoco",
                            "numpy")) -> dict:
    out = {"python": platform.python_version()}
    for name in names:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


# ---------------------------------------------------------------------------------------------
# The run (torch, imitation, stable-baselines3, sb3-contrib)


def settings_for(generator: str, num_envs: int, demo_transitions: int = 2000, steps_per_round: int = 5000,
                 disc_lr: float = 1e-3) -> dict:
    """Hyper-parameters of each generator (see the module docstring); JSON-able. The TRPO variant
    collects `steps_per_round` env steps per round (rounded down to a multiple of `num_envs`); its
    discriminator sees all `demo_transitions` expert transitions per update, or one round's worth,
    and learns at `disc_lr` (ours per task: `methods.TASK_DEFAULTS`). PPO keeps imitation's own 1e-3."""
    if generator == "ppo":
        steps_per_round = 2048
        return {"generator": "ppo", "steps_per_round": steps_per_round,
                "policy": "imitation FeedForward32Policy (2x32 tanh, shared trunk, separate heads)",
                "rl_kwargs": dict(learning_rate=3e-4, batch_size=64, n_epochs=10, ent_coef=0.0, gamma=0.99,
                                  gae_lambda=0.95, n_steps=steps_per_round // num_envs),
                "discriminator": {"hid_sizes": [32, 32], "activation": "ReLU", "normalize_input": "RunningNorm"},
                "gail_kwargs": dict(demo_batch_size=1024, n_disc_updates_per_round=4,
                                    gen_replay_buffer_capacity=steps_per_round, allow_variable_horizon=True),
                "disc_optimizer": {"cls": "Adam", "lr": 1e-3}}
    if generator == "trpo":
        n_steps = steps_per_round // num_envs
        return {"generator": "trpo", "steps_per_round": n_steps * num_envs,
                "policy": "sb3 MlpPolicy net_arch pi=[100, 100] vf=[100, 100], tanh",
                "rl_kwargs": dict(learning_rate=1e-3, n_steps=n_steps, batch_size=n_steps * num_envs // 4,
                                  n_critic_updates=5, gamma=0.99, gae_lambda=0.97, target_kl=0.01, cg_max_steps=10,
                                  cg_damping=0.1, line_search_shrinking_factor=0.8, line_search_max_iter=10,
                                  normalize_advantage=True),
                "discriminator": {"hid_sizes": [100, 100], "activation": "Tanh", "normalize_input": "RunningNorm"},
                "gail_kwargs": dict(demo_batch_size=min(demo_transitions, n_steps * num_envs),
                                    n_disc_updates_per_round=5, gen_replay_buffer_capacity=n_steps * num_envs,
                                    allow_variable_horizon=True),
                "disc_optimizer": {"cls": "AdamW", "lr": disc_lr, "weight_decay": 1e-4}}
    raise ValueError(f"unknown generator {generator!r}; expected 'ppo' or 'trpo'")


def run(args) -> dict:
    t_setup = time.perf_counter()
    import torch
    from imitation.algorithms.adversarial.gail import GAIL
    from imitation.data import rollout as im_rollout
    from imitation.data import types as im_types
    from imitation.data.wrappers import RolloutInfoWrapper
    from imitation.rewards.reward_nets import BasicRewardNet
    from imitation.util import logger as im_logger
    from imitation.util import networks as im_networks
    from imitation.util.util import make_vec_env
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy

    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    demos = read_demo_file(args.demos)
    meta = demos["metadata"]
    expert_score = float(args.expert_score if args.expert_score is not None else meta["expert_score_mean"])
    random_score = float(args.random_score if args.random_score is not None else meta["random_score_mean"])
    env_kwargs = dict(rng=rng, n_envs=args.num_envs, parallel=False, max_episode_steps=args.episode_length,
                      post_wrappers=[lambda env, _: RolloutInfoWrapper(env)])
    venv = make_vec_env(args.env_id, **env_kwargs)
    raw = demo_arrays(demos, args.demo_indices)
    space = venv.action_space
    clipped = args.clip_expert_actions and hasattr(space, "low")  # Box spaces only
    if clipped:
        raw = clip_actions(raw, space.low, space.high)
    trajectories = [im_types.Trajectory(obs=t["obs"], acts=t["acts"], infos=None, terminal=t["terminal"])
                    for t in raw]
    transitions = im_rollout.flatten_trajectories(trajectories)
    eval_venv = make_vec_env(args.env_id, **{**env_kwargs, "n_envs": args.eval_episodes, "rng": np.random.default_rng(
        args.seed + 1)})
    settings = settings_for(args.generator, args.num_envs, len(transitions), args.steps_per_round, args.disc_lr)
    if args.generator == "ppo":
        from imitation.policies.base import FeedForward32Policy

        gen = PPO(FeedForward32Policy, venv, seed=args.seed, device="cpu", **settings["rl_kwargs"])
        reward_net = BasicRewardNet(venv.observation_space, venv.action_space,
                                    normalize_input_layer=im_networks.RunningNorm)
    else:
        from sb3_contrib import TRPO

        policy_kwargs = dict(net_arch=dict(pi=[100, 100], vf=[100, 100]), activation_fn=torch.nn.Tanh)
        gen = TRPO("MlpPolicy", venv, seed=args.seed, device="cpu", policy_kwargs=policy_kwargs,
                   **settings["rl_kwargs"])
        reward_net = BasicRewardNet(venv.observation_space, venv.action_space, hid_sizes=(100, 100),
                                    activation=torch.nn.Tanh, normalize_input_layer=im_networks.RunningNorm)
    disc_opt_kwargs = dict(settings["disc_optimizer"])  # what the result file records is what runs
    disc_opt_cls = getattr(torch.optim, disc_opt_kwargs.pop("cls"))
    log_dir = args.log_dir or os.path.join("/tmp", f"imitation_gail_{os.getpid()}")
    trainer = GAIL(demonstrations=transitions, venv=venv, gen_algo=gen, reward_net=reward_net,
                   disc_opt_cls=disc_opt_cls, disc_opt_kwargs=disc_opt_kwargs, log_dir=log_dir,
                   custom_logger=im_logger.configure(log_dir, format_strs=[]), **settings["gail_kwargs"])
    setup_seconds = time.perf_counter() - t_setup

    def evaluate():
        t0 = time.perf_counter()
        rets, _ = evaluate_policy(gen.policy, eval_venv, n_eval_episodes=args.eval_episodes, deterministic=False,
                                  return_episode_rewards=True)
        return float(np.mean(rets)), float(np.std(rets)), time.perf_counter() - t0

    from imitation.util.networks import training as im_training

    train_seconds = eval_seconds = 0.0
    env_steps = rounds = 0
    next_eval = args.eval_every_steps
    curve = []
    threshold_reached = None
    while env_steps + trainer.gen_train_timesteps <= args.max_steps and train_seconds < args.max_seconds:
        t0 = time.perf_counter()
        # one round of AdversarialTrainer.train (imitation 1.0.1), without its tqdm bar and callback
        trainer.train_gen(trainer.gen_train_timesteps)
        for _ in range(trainer.n_disc_updates_per_round):
            with im_training(trainer.reward_train):
                trainer.train_disc()
        trainer.logger.dump(trainer._global_step)
        train_seconds += time.perf_counter() - t0
        env_steps += trainer.gen_train_timesteps
        rounds += 1
        if env_steps >= next_eval or env_steps + trainer.gen_train_timesteps > args.max_steps:
            next_eval += args.eval_every_steps
            mean, std, secs = evaluate()
            eval_seconds += secs
            curve.append({"round": rounds, "env_steps": env_steps, "train_seconds": train_seconds,
                          "return_mean": mean, "return_std": std})
            if args.verbose:
                print(f"  {args.generator} seed {args.seed}: {env_steps:8d} steps  {train_seconds:7.1f} s  "
                      f"return {mean:7.2f} +- {std:6.2f}", flush=True)
            if threshold_reached is None and normalized(mean, expert_score, random_score) >= args.fraction:
                threshold_reached = len(curve) - 1
                if args.stop_at_threshold:
                    break
    series = ([c["return_mean"] for c in curve], [c["env_steps"] for c in curve], [c["train_seconds"] for c in curve])
    crossing = first_crossing(*series, expert_score, random_score, args.fraction)
    level = level_crossing(*series, expert_score, random_score, args.fraction, args.level_evaluations)
    return {
        "side": "imitation", "algorithm": f"imitation GAIL + {args.generator.upper()}",
        "env": f"gymnasium {args.env_id}, max_episode_steps={args.episode_length}", "num_envs": args.num_envs,
        "seed": args.seed, "num_demo_trajectories": len(trajectories),
        "demo_transitions": int(len(transitions)), "expert_score": expert_score, "random_score": random_score,
        "fraction": args.fraction, "threshold_return": random_score + args.fraction * (expert_score - random_score),
        "time_to_threshold_seconds": crossing and crossing["seconds"],
        "steps_to_threshold": crossing and crossing["env_steps"], "crossing": crossing,
        "steps_to_level": level and level["env_steps"], "level": level,
        "expert_actions": "clipped to the action space" if clipped else "as stored",
        "final_return": curve[-1]["return_mean"] if curve else None,
        "best_return": max((c["return_mean"] for c in curve), default=None),
        "train_env_steps": env_steps, "rounds": rounds, "train_seconds": train_seconds,
        "env_steps_per_second": env_steps / train_seconds if train_seconds else None,
        "env_steps_per_second_includes": "generator rollouts and updates, discriminator updates, imitation's "
                                         "buffering and reward wrappers; not evaluation, not setup",
        "eval_seconds": eval_seconds, "setup_seconds": setup_seconds,
        "stopped_by": ("threshold" if args.stop_at_threshold and crossing else
                       "max_seconds" if train_seconds >= args.max_seconds else "max_steps"),
        "caps": {"max_steps": args.max_steps, "max_seconds": args.max_seconds},
        "eval": {"every_steps": args.eval_every_steps, "episodes": args.eval_episodes, "deterministic": False},
        "torch_threads": torch.get_num_threads(), "settings": settings, "versions": package_versions(),
        "curve": curve,
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    here = os.path.dirname(os.path.abspath(__file__))
    parser.add_argument("--demos", default=os.path.join(here, "..", "simile_jax", "assets", "demos", "cartpole.npz"))
    parser.add_argument("--demo-indices", type=int, nargs="+", default=None, help="trajectories used (default all)")
    parser.add_argument("--env-id", default="CartPole-v1", help="gymnasium id")
    parser.add_argument("--episode-length", type=int, default=200, help="max_episode_steps")
    parser.add_argument("--steps-per-round", type=int, default=5000, help="TRPO's env steps per round")
    parser.add_argument("--generator", choices=["ppo", "trpo"], default="trpo")
    parser.add_argument("--num-envs", type=int, default=8)
    parser.add_argument("--disc-lr", type=float, default=1e-3, help="the TRPO variant's discriminator learning rate")
    parser.add_argument("--max-steps", type=int, default=500_000, help="cap on training env steps")
    parser.add_argument("--max-seconds", type=float, default=600.0, help="cap on training seconds")
    parser.add_argument("--eval-every-steps", type=int, default=5000)
    parser.add_argument("--eval-episodes", type=int, default=16)
    parser.add_argument("--fraction", type=float, default=0.9)
    parser.add_argument("--expert-score", type=float, default=None, help="default: the demo file's metadata")
    parser.add_argument("--random-score", type=float, default=None, help="default: the demo file's metadata")
    parser.add_argument("--stop-at-threshold", action="store_true")
    parser.add_argument("--level-evaluations", type=int, default=3,
                        help="evaluations in a row at or above the fraction that make the level criterion")
    parser.add_argument("--clip-expert-actions", action="store_true",
                        help="clip the demonstrations' actions to the action space (Box spaces), as the generator's "
                        "recorded actions are")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--log-dir", default=None)
    parser.add_argument("--out", default=None, help="JSON file (default: print only)")
    parser.add_argument("--verbose", action="store_true")
    args = parser.parse_args(argv)
    result = run(args)
    text = json.dumps(result, indent=1)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    print(json.dumps({k: result[k] for k in ("algorithm", "time_to_threshold_seconds", "steps_to_threshold",
                                              "final_return", "env_steps_per_second", "train_env_steps")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
