"""Training: one jitted iteration = rollout -> (discriminator | reward net) -> GAE -> TRPO step -> value fit.

TRPO's objective on the rollout (surrogate, KL, the Fisher's envs) is `trpo_objective.py`, bound
here with `functools.partial`.

`make_trainer(config, env)` returns a `Trainer` of pure functions over a `TrainState`:

- `init(key) -> TrainState`
- `iteration(state, expert=None) -> (state, metrics)`: one whole IRL / GAIL / RL iteration, one XLA
  program.
- `run(state, num_evals, expert=None) -> (state, metrics)`: `num_evals` blocks of
  `config.eval_every` iterations (a `lax.scan` of scans), each block followed by an evaluation of
  the policy on the true reward. Hosts call it in chunks to log, draw progress and checkpoint in
  between.

`expert` is the demonstrations as the classifier reads them, `expert_data(demos, env)` (an
`ExpertData`; None, the default, for method "rl"): always an argument, never a constant of the
functions, so under `jit` (`vmap` it with `in_axes=None`) the program holds only its shapes and
does not grow with the number of demonstrations (`benchmarks/demo_constants.py`).

`make_train(config, env)` wraps them as one pure `train(key, expert=None) -> (state, metrics)`, so
`jax.jit(jax.vmap(train, in_axes=(0, None)))(keys, expert)` runs many seeds in one program.

Devices (`docs/devices.md`): with `mesh=make_mesh(devices)`, both shard the env batch B of the
rollout state over the mesh's `"envs"` axis (`with_sharding_constraint`; the program is the same
for one device or many, and XLA inserts the cross-device reductions of every mean over the batch);
`state_shardings` / `shard_state` give the per-leaf layout of a `TrainState` for `jit` boundaries.

Methods (`config.method`): `"rl"` trains on the environment's true reward (experts); `"gail"` and
`"irl"` on the learned signal of `classifier.py`. SIMILE is a set of switches:
`policy="lstm"`, `classifier="lstm"`, `fusion="adaboost"` (see `methods.py`).
"""

from __future__ import annotations

import functools
import math
import typing
from collections.abc import Callable
from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax

from simile_jax import advantages, checks, classifier, data, networks, normalizer, rollout, switches, trpo
from simile_jax import trpo_objective as objective


def _static(default):
    return flax.struct.field(pytree_node=False, default=default)


@flax.struct.dataclass
class TrainConfig:
    """Everything a training run depends on but the key. The static fields shape the program: the
    string switches (each a `Literal` of `switches.py`), the sizes and counts, and `fisher_fraction`,
    a float that sets how many envs the Fisher reads. The other float fields are array leaves, so a
    sweep may `vmap` over them."""

    method: switches.Method = _static("gail")  # "rl" (true reward, experts), "gail" or "irl"
    policy: switches.Torso = _static("mlp")  # policy torso: "mlp" or "lstm" (SIMILE)
    classifier: switches.Torso = _static("mlp")  # discriminator / reward-net torso: "mlp" or "lstm"
    fusion: switches.Fusion = _static("none")  # per-step output fusion: "none" or "adaboost"
    # with fusion, the policy's per-step rewards: "alpha" (weighted by alpha_t / mean alpha, step t of
    # its classifier window) or "uniform" (unweighted; the alphas then only fuse the classifier's loss)
    fusion_reward: switches.FusionReward = _static("alpha")
    # with fusion, the rule that makes the alphas (adaboost.py, docs/simile.md): "sequential" (discrete
    # AdaBoost walking the window's steps t = 0..W-1 in order), "independent" (each step's own error
    # under uniform weights) or "greedy" (AdaBoost choosing from the pool of the W steps)
    fusion_alphas: switches.FusionAlphas = _static("sequential")
    # when the policy's reward is scored: "after-update" (by the classifier just updated on this
    # batch) or "before-update" (GAIL's code: by the classifier as it was, params and alphas, then update)
    reward_timing: switches.RewardTiming = _static("after-update")
    # whether the LSTM policy reads a_{t-1} beside s_t (False: s_t alone, no action input at all)
    policy_prev_action: bool = _static(True)
    # reward sign: "positive" (GAIL -log(1-D), IRL R + r_max) or "negative"
    reward_form: switches.RewardForm = _static("positive")
    num_envs: int = _static(100)  # B, parallel environments
    rollout_length: int = _static(50)  # T, steps per env per iteration
    # W, steps per window of the classifier (its LSTM starts each window afresh; AdaBoost fuses W
    # per-step outputs): a divisor of T, each env's T steps cut into T / W windows; 0: W = T
    classifier_window: int = _static(0)
    # how each iteration's B T expert steps are drawn: "windows" (B T / W windows of W consecutive
    # steps, what an LSTM classifier or AdaBoost fusion needs) or "steps" (each step drawn on its
    # own, as GAIL's code and `imitation` do; only for a classifier that reads each step alone: an
    # MLP torso without fusion)
    expert_batch: switches.ExpertBatch = _static("windows")
    num_iterations: int = _static(100)  # total iterations of `train`
    eval_every: int = _static(10)  # iterations between evaluations on the true reward
    eval_episodes: int = _static(16)  # episodes per evaluation
    hidden_size: int = _static(100)  # units per hidden layer (MLP) or LSTM units
    lstm_unroll: int = _static(1)  # steps per loop iteration of the LSTM's sequence scan (speed only)
    value_epochs: int = _static(5)  # passes of value regression per iteration
    value_minibatches: int = _static(4)  # minibatches per pass
    classifier_steps: int = _static(5)  # optimiser steps of the discriminator / reward net per iteration
    cg_iters: int = _static(10)  # conjugate-gradient iterations of TRPO
    backtrack_iters: int = _static(10)  # line-search steps of TRPO
    # share of the B envs whose steps enter TRPO's Fisher-vector products (a random subset of whole
    # env sequences each iteration; the GAIL paper's code uses 0.1 of the samples). The gradient and
    # the line search always use the whole batch. Static: it sets the number of envs, a shape.
    fisher_fraction: float = _static(1.0)
    gamma: float = 0.99  # discount
    gae_lambda: float = 0.97  # GAE lambda
    max_kl: float = 0.01  # TRPO KL bound
    cg_damping: float = 0.1  # Fisher damping
    entropy_coef: float = 0.0  # entropy bonus lambda * H(pi) in the surrogate
    init_log_std: float = 0.0  # the Gaussian policy's log-std at initialisation (continuous actions only)
    value_lr: float = 1e-3  # Adam learning rate of the value net
    classifier_lr: float = 1e-3  # Adam learning rate of the discriminator / reward net
    classifier_weight_decay: float = 1e-4  # decoupled weight decay of the discriminator / reward net
    r_max: float = 1.0  # IRL reward bound |R| <= r_max
    expert_score: float = 1.0  # true return of the expert (for the normalised score)
    random_score: float = 0.0  # true return of a uniformly random policy


# the string switches of TrainConfig: field -> its Literal (validate_config checks each)
SWITCHES = {name: hint for name, hint in typing.get_type_hints(TrainConfig).items()
            if typing.get_origin(hint) is typing.Literal}


def validate_config(config: TrainConfig) -> None:
    """Raises ValueError naming the field for an impossible configuration."""
    for name, switch in SWITCHES.items():
        switches.check(name, getattr(config, name), switch)
    if config.expert_batch == "steps" and (config.classifier != "mlp" or config.fusion != "none"):
        raise ValueError(f"expert_batch='steps' draws expert steps one by one, for a classifier that reads each "
                         f"step alone; classifier {config.classifier!r} with fusion {config.fusion!r} reads windows: "
                         "use expert_batch='windows'")
    if not isinstance(config.policy_prev_action, bool):
        raise ValueError(f"policy_prev_action must be True or False, got {config.policy_prev_action!r}")
    if not config.policy_prev_action and config.policy != "lstm":
        raise ValueError("policy_prev_action=False changes only the LSTM policy (the MLP policy sees s_t alone); "
                         "leave it True with policy 'mlp'")
    for name in ("num_envs", "rollout_length", "num_iterations", "eval_every", "eval_episodes", "hidden_size",
                 "lstm_unroll", "value_epochs", "value_minibatches", "classifier_steps", "cg_iters", "backtrack_iters",
                 "classifier_window"):
        value = getattr(config, name)
        if not checks.is_int(value):
            raise ValueError(f"{name} must be an integer, got {value!r} ({type(value).__name__})")
        minimum = 0 if name == "classifier_window" else 1
        if value < minimum:
            raise ValueError(f"{name} must be >= {minimum}, got {value}")
    for name in ("gamma", "gae_lambda", "max_kl", "cg_damping", "entropy_coef", "init_log_std", "value_lr",
                 "classifier_lr", "classifier_weight_decay", "r_max", "expert_score", "random_score"):
        value = getattr(config, name)
        if isinstance(value, (str, bool)) or not (isinstance(value, (int, float)) or hasattr(value, "dtype")):
            raise ValueError(f"{name} must be a number (or an array of them, to vmap over), got {value!r}")
        if isinstance(value, (int, float)) and not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value}")
    window = int(config.classifier_window)
    if window < 0 or window > config.rollout_length or (window and config.rollout_length % window):
        raise ValueError(f"classifier_window must divide rollout_length ({config.rollout_length}) or be 0 "
                         f"(the whole rollout), got {config.classifier_window}")
    fraction = config.fisher_fraction
    if isinstance(fraction, (bool, np.bool_)) or not isinstance(fraction, (int, float, np.integer, np.floating)) \
            or not 0.0 < fraction <= 1.0:
        raise ValueError(f"fisher_fraction must be a number in (0, 1] (static: it sets the Fisher's number of "
                         f"envs), got {fraction!r}")
    if config.num_iterations % config.eval_every:
        raise ValueError(f"num_iterations ({config.num_iterations}) must be a multiple of eval_every "
                         f"({config.eval_every})")
    if (config.num_envs * config.rollout_length) % config.value_minibatches:
        raise ValueError(f"num_envs * rollout_length ({config.num_envs * config.rollout_length}) must be a "
                         f"multiple of value_minibatches ({config.value_minibatches})")
    if config.fusion == "adaboost" and config.method == "rl":
        raise ValueError("fusion='adaboost' needs a learned classifier (method 'gail' or 'irl')")
    for name, low, high in (("gamma", 0.0, 1.0), ("gae_lambda", 0.0, 1.0), ("max_kl", 0.0, 1.0)):
        value = getattr(config, name)
        if isinstance(value, (int, float)) and not (low < value <= high):
            raise ValueError(f"{name} must be in ({low}, {high}], got {value}")
    for name in ("cg_damping", "value_lr", "classifier_lr", "r_max"):
        value = getattr(config, name)
        if isinstance(value, (int, float)) and not value > 0:
            raise ValueError(f"{name} must be > 0, got {value}")
    for name in ("entropy_coef", "classifier_weight_decay"):
        value = getattr(config, name)
        if isinstance(value, (int, float)) and value < 0:
            raise ValueError(f"{name} must be >= 0, got {value}")
    if isinstance(config.expert_score, (int, float)) and config.expert_score == config.random_score:
        raise ValueError(f"expert_score and random_score are both {config.expert_score}: the normalised score "
                         f"(score - random) / (expert - random) needs them apart")


@flax.struct.dataclass
class TrainState:
    """The whole state of a run; every leaf has the run's own values (seeds `vmap` over it)."""

    policy_params: Any
    value_params: Any
    value_opt_state: Any
    obs_stats: normalizer.RunningStats
    classifier_state: Any  # classifier.ClassifierState, or () for method "rl"
    rollout_state: rollout.RolloutState
    key: jax.Array
    iteration: jax.Array  # int32, iterations done


class ExpertData(flax.struct.PyTreeNode):
    """The demonstrations as the classifier reads them: their real steps end to end
    (`classifier.expert_stream`), obs [N, O] normalised by their own statistics, actions [N] or
    [N, A], reset [N]; `obs_mean`, `obs_std` [O] normalise the policy's steps alike. `held_out`:
    the held-out demonstrations' `(obs [M, O], actions, reset [M])` the same way (normalised by the
    training demonstrations' statistics), or None."""

    obs: jax.Array
    actions: jax.Array
    reset: jax.Array
    obs_mean: jax.Array
    obs_std: jax.Array
    held_out: tuple | None = None


def expert_data(demos, env, held_out_demos=None) -> ExpertData:
    """`demos` (trajectory-major, see `simile_jax.data`) as `ExpertData`, normalised by their stats, with
    `held_out_demos` (if given) normalised alike; `data.DemoFormatError` unless both fit `env`'s
    spaces (`data.check_fits`).

    `held_out_demos` (the test part of `data.train_test_split`): demonstrations the classifier never
    trains on; each iteration then logs `classifier/held_out_expert_accuracy`, the share of the
    steps of `min(HELD_OUT_WINDOWS, B T / W)` random windows of them that the updated classifier
    calls "expert", beside `classifier/expert_accuracy` on its training windows (a gap between the
    two is overfitting to the K demonstrations). It changes nothing else: no draw of the run's keys
    moves.
    """
    if demos is None:
        raise ValueError("expert_data needs the demonstrations (a data.Demos), got None")
    demos = data.check_fits(demos, env, source="expert_data's demos")
    if held_out_demos is not None:
        held_out_demos = data.check_fits(held_out_demos, env, source="expert_data's held_out_demos")
    mean, std = data.expert_stats(demos)

    def stream(d):
        obs, actions, reset = classifier.expert_stream((np.asarray(d.obs, np.float32) - mean) / std, d.actions,
                                                       d.lengths)
        return jnp.asarray(obs), jnp.asarray(actions), jnp.asarray(reset)

    held_out = None if held_out_demos is None else stream(held_out_demos)
    return ExpertData(*stream(demos), jnp.asarray(mean), jnp.asarray(std), held_out)


# held-out expert windows scored per iteration (`classifier/held_out_expert_accuracy`), at most as many as the
# classifier's training batch (B T / W), so the scoring costs at most one forward pass of that batch
HELD_OUT_WINDOWS = 1024


class Trainer(NamedTuple):
    """The pure functions of a run (see the module docstring)."""

    init: Callable[[jax.Array], TrainState]
    iteration: Callable[[TrainState, ExpertData | None], tuple[TrainState, dict]]
    run: Callable[[TrainState, int, ExpertData | None], tuple[TrainState, dict]]
    # (state, key, num_episodes=config.eval_episodes) -> true returns [num_episodes]
    evaluate: Callable[..., jax.Array]


ENV_AXIS = "envs"  # the mesh axis the env batch B is sharded over


def make_mesh(devices=None) -> jax.sharding.Mesh:
    """The 1-D mesh (axis `"envs"`) that the env batch is sharded over.

    `devices`: None for every visible device (`jax.devices()`: under `jax.distributed`, every
    host's), an int N for the first N of them, a sequence of `jax.Device`, or a ready `Mesh` with an
    `"envs"` axis (returned as is; its other axes, if any, replicate). ValueError if N is not
    between 1 and the number of visible devices.
    """
    if isinstance(devices, jax.sharding.Mesh):
        if ENV_AXIS not in devices.axis_names:
            raise ValueError(f"the mesh must have an {ENV_AXIS!r} axis; it has {devices.axis_names}")
        return devices
    visible = jax.devices()
    if devices is None:
        chosen = visible
    elif isinstance(devices, (int, np.integer)) and not isinstance(devices, bool):
        n = int(devices)
        if n < 1:
            raise ValueError(f"the number of devices must be >= 1, got {n}")
        if n > len(visible):
            raise ValueError(f"{n} devices asked for, but {len(visible)} {visible[0].platform} device"
                             f"{'s are' if len(visible) > 1 else ' is'} visible")
        chosen = visible[:n]
    else:
        chosen = list(devices)
        if not chosen:
            raise ValueError("an empty list of devices")
    return jax.sharding.Mesh(np.array(chosen), (ENV_AXIS,))


def check_num_envs(num_envs: int, mesh: jax.sharding.Mesh) -> None:
    """ValueError unless `num_envs` is a multiple of the mesh's `"envs"` size (the devices sharing the batch)."""
    n = mesh.shape[ENV_AXIS]
    if num_envs % n:
        raise ValueError(f"num_envs ({num_envs}) must be a multiple of the number of devices ({n}) the env batch "
                         f"is sharded over; choose num_envs or the devices (--devices) to fit")


def state_shardings(state, mesh: jax.sharding.Mesh, env_axis: int = 0):
    """A `NamedSharding` for every leaf of `state` (a `TrainState`, or `jax.eval_shape` of one).

    The leaves of `state.rollout_state` (env states, policy carries, previous actions, reset flags:
    all `[..., B, ...]`) are sharded over the mesh's `"envs"` axis at dimension `env_axis` (0 for
    one run's state, 1 for a seeds-vmapped `[S, B, ...]` one); every other leaf (parameters,
    optimiser states, normaliser, classifier state, keys, counters) is replicated. The batch leaves
    are chosen by where they sit in the `TrainState`, not by their shapes. ValueError if a rollout
    leaf's dimension `env_axis` is not a multiple of the devices.
    """
    replicated = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    batched = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(*([None] * env_axis), ENV_AXIS))

    def batch_leaf(x):
        if len(x.shape) <= env_axis:
            raise ValueError(f"a rollout-state leaf of shape {x.shape} has no env axis at dimension {env_axis}")
        check_num_envs(x.shape[env_axis], mesh)
        return batched

    return jax.tree.map(lambda _: replicated, state).replace(rollout_state=jax.tree.map(batch_leaf,
                                                                                         state.rollout_state))


def shard_state(state, mesh: jax.sharding.Mesh, env_axis: int = 0):
    """`state` placed by `state_shardings` (`jax.device_put`): rollout leaves split over the devices."""
    return jax.device_put(state, state_shardings(state, mesh, env_axis))


def make_trainer(config: TrainConfig, env, mesh: jax.sharding.Mesh | None = None) -> Trainer:
    """Builds the pure functions of a run of `config` on `env`; unless method is "rl", `iteration`
    and `run` imitate the demonstrations given them as `expert` (`expert_data`).

    With `mesh` (`make_mesh`), the rollout state's env axis is constrained to the mesh's `"envs"`
    axis wherever it is made (`init`, each `iteration`), also under `vmap` over seeds; ValueError if
    `config.num_envs` is not a multiple of its size. Without, the program carries no sharding.
    """
    validate_config(config)
    cfg = config
    if mesh is not None:
        check_num_envs(cfg.num_envs, mesh)
        batch_sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(ENV_AXIS))

    def constrain(rollout_state):
        """The rollout state `[B, ...]` split over the mesh's devices (no-op without a mesh)."""
        if mesh is None:
            return rollout_state
        return jax.tree.map(lambda x: jax.lax.with_sharding_constraint(x, batch_sharding), rollout_state)

    policy = networks.make_policy(cfg.policy, env.observation_size, env.action_size, env.discrete, cfg.hidden_size,
                                  cfg.lstm_unroll, prev_action=cfg.policy_prev_action)
    value_net = networks.make_value(env.observation_size, cfg.hidden_size)
    value_opt = optax.adam(cfg.value_lr)
    classifier_opt = optax.adamw(cfg.classifier_lr, weight_decay=cfg.classifier_weight_decay)
    trpo_config = trpo.TRPOConfig(max_kl=cfg.max_kl, cg_iters=cfg.cg_iters, cg_damping=cfg.cg_damping,
                                  backtrack_iters=cfg.backtrack_iters)
    B, T = cfg.num_envs, cfg.rollout_length
    policy_step = functools.partial(objective.policy_step, policy=policy, config=trpo_config,
                                    entropy_coef=cfg.entropy_coef,
                                    fisher_num_envs=fisher_env_count(cfg.fisher_fraction, B),
                                    fisher_blocks=fisher_blocks(cfg.fisher_fraction, B))
    value_row_blocks = value_blocks(B, T, cfg.value_minibatches)
    dist = policy.distribution

    learner = None
    W = cfg.classifier_window or T
    if cfg.method != "rl":
        net = networks.make_classifier(cfg.classifier, env.observation_size, env.action_size, env.discrete,
                                       cfg.hidden_size, cfg.lstm_unroll)
        learner_args = dict(window=W, optimizer=classifier_opt, num_steps=cfg.classifier_steps, fusion=cfg.fusion,
                            fusion_alphas=cfg.fusion_alphas, fusion_reward=cfg.fusion_reward,
                            reward_form=cfg.reward_form)
        if cfg.method == "gail":
            learner = classifier.make_gail(net, **learner_args)
        else:
            learner = classifier.make_irl(net, **learner_args, r_max=cfg.r_max)

    def init(key):
        key_policy, key_value, key_classifier, key_env, key_run = jax.random.split(key, 5)
        policy_params = policy.init(key_policy)
        if not env.discrete:
            log_std = jnp.full_like(policy_params["log_std"], cfg.init_log_std)
            policy_params = {**policy_params, "log_std": log_std}
        value_params = value_net.init(key_value)
        return TrainState(
            policy_params=policy_params,
            value_params=value_params,
            value_opt_state=value_opt.init(value_params),
            obs_stats=normalizer.init_stats(env.observation_size),
            classifier_state=learner.init(key_classifier) if learner else (),
            rollout_state=constrain(rollout.init_rollout_state(env, policy, key_env, B)),
            key=key_run,
            iteration=jnp.zeros((), jnp.int32),
        )

    def learned_reward(state, traj, key, expert):
        policy_batch = policy_windows((traj.obs - expert.obs_mean) / expert.obs_std, traj.action, traj.reset, W)
        sample = classifier.sample_expert_steps if cfg.expert_batch == "steps" else classifier.sample_expert_windows
        expert_batch = sample(key, expert.obs, expert.actions, expert.reset, W, B * (T // W))
        if cfg.reward_timing == "before-update":  # scored by the classifier as it was (GAIL's code)
            reward = learner.reward(state.classifier_state, policy_batch)
        classifier_state, metrics = learner.update(state.classifier_state, expert_batch, policy_batch)
        if expert.held_out is not None:
            held_out = classifier.sample_expert_windows(jax.random.fold_in(key, 1), *expert.held_out, W,
                                                        min(HELD_OUT_WINDOWS, B * (T // W)))
            metrics["held_out_expert_accuracy"] = jnp.mean(learner.scores(classifier_state, held_out) > 0)
        if cfg.reward_timing == "after-update":  # scored by the classifier just updated on this batch
            reward = learner.reward(classifier_state, policy_batch)
        return classifier_state, steps_of(reward, T), metrics

    def iteration(state: TrainState, expert: ExpertData | None = None):
        if learner is not None and expert is None:
            raise ValueError(f"method {cfg.method!r} imitates demonstrations: pass them as expert "
                             f"(train.expert_data(demos, env))")
        key, key_rollout, key_expert, key_value = jax.random.split(state.key, 4)
        stats = state.obs_stats
        start_state = constrain(state.rollout_state)
        with jax.named_scope("rollout"):  # scopes name the ops of each stage in profiles
            rollout_state, traj = rollout.rollout(env, policy, state.policy_params, stats, start_state, key_rollout,
                                                  T)
        rollout_state = constrain(rollout_state)
        metrics = {}
        if learner is None:
            classifier_state, reward = (), traj.true_reward
        else:
            with jax.named_scope("classifier"):
                classifier_state, reward, cmetrics = learned_reward(state, traj, key_expert, expert)
            metrics.update({f"classifier/{k}": v for k, v in cmetrics.items()})

        with jax.named_scope("advantages"):
            obs_n = normalizer.normalize(stats, traj.obs)
            value_t = value_net.apply(state.value_params, obs_n)
            next_value_t = value_net.apply(state.value_params, normalizer.normalize(stats, traj.final_obs))
            terminated = traj.done * (1.0 - traj.truncation)
            adv = advantages.batched_gae(reward, cfg.gamma * (1.0 - terminated), value_t, next_value_t, traj.done,
                                         cfg.gae_lambda)
            targets = advantages.value_targets(adv, value_t)
            adv_n = (adv - adv.mean()) / (adv.std() + 1e-8)

        with jax.named_scope("trpo"):
            batch = objective.PolicyBatch(start_state.carry, obs_n, traj.prev_action, traj.reset, traj.action,
                                          traj.log_prob, jax.lax.stop_gradient(traj.dist_params), adv_n)
            policy_params, info = policy_step(state.policy_params, batch, jax.random.fold_in(key_value, 1))
        with jax.named_scope("value_fit"):
            value_params, value_opt_state, value_loss = trpo.value_regression(
                value_net.apply, value_opt, state.value_params, state.value_opt_state,
                obs_n, targets, key_value, cfg.value_epochs, cfg.value_minibatches, blocks=value_row_blocks)
        true_return, episodes = rollout.mean_completed_return(traj)
        metrics.update({
            "true_return": true_return,
            "episodes": episodes,
            "reward_mean": jnp.mean(reward),
            "entropy": jnp.mean(dist.entropy(traj.dist_params)),
            "value_loss": value_loss,
            "trpo/kl": info.kl,
            "trpo/accepted": info.accepted.astype(jnp.float32),
            "trpo/improvement": info.improvement,
            "trpo/num_backtracks": info.num_backtracks.astype(jnp.float32),
            "trpo/nonfinite": info.nonfinite.astype(jnp.float32),
        })
        new_state = TrainState(
            policy_params=policy_params,
            value_params=value_params,
            value_opt_state=value_opt_state,
            obs_stats=normalizer.update_stats(stats, traj.obs),
            classifier_state=classifier_state,
            rollout_state=rollout_state,
            key=key,
            iteration=state.iteration + 1,
        )
        metrics.update(guards(traj.obs, reward, metrics.get("classifier/nonfinite", 0.0),
                              [info.grad_norm, metrics.get("classifier/grad_norm", 0.0)], new_state))
        return new_state, metrics

    def evaluate(state: TrainState, key, num_episodes: int = cfg.eval_episodes):
        """True returns [num_episodes] of the current policy, one episode per fresh env."""
        return rollout.evaluate(env, policy, state.policy_params, state.obs_stats, key, num_episodes)

    def run(state: TrainState, num_evals: int, expert: ExpertData | None = None):
        def block(state, _):
            state, metrics = jax.lax.scan(lambda s, _: iteration(s, expert), state, None, cfg.eval_every)
            key_eval, key = jax.random.split(state.key)
            returns = evaluate(state.replace(key=key), key_eval)
            state = state.replace(key=key)
            evals = {"eval/return_mean": jnp.mean(returns), "eval/return_std": jnp.std(returns),
                     "eval/iteration": state.iteration}
            return state, (metrics, evals)

        state, (metrics, evals) = jax.lax.scan(block, state, None, num_evals)
        metrics = jax.tree.map(lambda x: x.reshape((num_evals * cfg.eval_every,) + x.shape[2:]), metrics)
        return state, {"train": metrics, "eval": evals}

    return Trainer(init=init, iteration=iteration, run=run, evaluate=evaluate)


def windows_of(x: jax.Array, window: int) -> jax.Array:
    """Cuts each env's T steps into T / W windows: `[T, B, ...] -> [W, B * T / W, ...]`, column
    `b * T / W + j` holding steps `j W .. j W + W - 1` of env `b` (env-major, so a batch split over
    devices along B stays split along the windows)."""
    T, B = x.shape[:2]
    x = x.reshape((T // window, window, B) + x.shape[2:])
    return jnp.moveaxis(x, 0, 2).reshape((window, B * (T // window)) + x.shape[3:])


def steps_of(x: jax.Array, rollout_length: int) -> jax.Array:
    """The inverse of `windows_of`: `[W, B * T / W, ...] -> [T, B, ...]`."""
    W, n = x.shape[:2]
    per_env = rollout_length // W
    x = x.reshape((W, n // per_env, per_env) + x.shape[2:])
    return jnp.moveaxis(x, 2, 0).reshape((rollout_length, n // per_env) + x.shape[3:])


def policy_windows(obs: jax.Array, action: jax.Array, reset: jax.Array, window: int) -> classifier.SequenceBatch:
    """The classifier's batch of the policy's rollout: obs `[T, B, O]` (normalised), action `[T, B(, A)]`
    and reset `[T, B]` as `B * T / W` windows of W steps (`windows_of`), each starting afresh."""
    reset = windows_of(reset, window).at[0].set(1.0)
    return classifier.SequenceBatch(obs=windows_of(obs, window), action=windows_of(action, window), reset=reset,
                                    mask=jnp.ones(reset.shape, jnp.float32))


LOCAL_DEVICES = 8  # per-env sampling stays on each device, and alike, for any device count dividing this


def block_counts(num_envs: int) -> list[int]:
    """Into how many equal contiguous blocks of envs the iteration's per-env sampling (the Fisher's
    envs, the value fit's minibatch rows) may cut the batch, to draw from each block alike: the
    divisors of `gcd(num_envs, LOCAL_DEVICES)`, ascending.

    A mesh of N devices with N dividing the count used holds whole blocks on each device, so every
    device draws its share from its own envs, and the draws are the same for each such N
    (docs/devices.md)."""
    most = math.gcd(num_envs, LOCAL_DEVICES)
    return [g for g in range(1, most + 1) if most % g == 0]


def fisher_blocks(fraction: float, num_envs: int) -> int:
    """Blocks of envs (`block_counts`) the Fisher's envs are drawn from: the most that each keep
    at least one env."""
    return max(g for g in block_counts(num_envs) if g <= max(1.0, float(fraction) * num_envs))


def fisher_env_count(fraction: float, num_envs: int) -> int:
    """Envs whose steps enter the Fisher-vector products: about `fraction` of `num_envs`, the same
    number from each of `fisher_blocks` blocks (at least one each; all envs at `fraction=1`)."""
    blocks = fisher_blocks(fraction, num_envs)
    per_block = num_envs // blocks
    return blocks * max(1, min(per_block, round(float(fraction) * per_block)))


def value_blocks(num_envs: int, rollout_length: int, num_minibatches: int) -> int:
    """Blocks of envs (`block_counts`) the value fit's minibatch rows are drawn from: the most whose
    `rollout_length * num_envs / blocks` rows each split evenly into the minibatches."""
    rows = num_envs * rollout_length
    return max(g for g in block_counts(num_envs) if (rows // g) % num_minibatches == 0)


def count_nonfinite(tree) -> jax.Array:
    """Number of NaN / inf entries over the float leaves of `tree` (float32 scalar; keys and ints skipped)."""
    counts = [jnp.sum(~jnp.isfinite(x)) for x in jax.tree.leaves(tree)
              if jnp.issubdtype(jnp.asarray(x).dtype, jnp.inexact)]
    return sum(counts, jnp.zeros((), jnp.int32)).astype(jnp.float32)


def guards(obs, reward, classifier_nonfinite, grad_norms, new_state) -> dict:
    """The iteration's numerical guards (float32 scalars), counts of non-finite values in
    `guard/nonfinite_obs` the rollout's observations [T, B, O], `guard/nonfinite_reward` the rewards
    trained on [T, B], `guard/nonfinite_classifier` the classifier's scores in its last update (0 for
    "rl"), `guard/nonfinite_grad` the gradient norms (TRPO's policy gradient, the classifier's) and
    `guard/nonfinite_state` the whole new `TrainState`; hosts stop a run whose state count is > 0."""
    return {
        "guard/nonfinite_obs": count_nonfinite(obs),
        "guard/nonfinite_reward": count_nonfinite(reward),
        "guard/nonfinite_classifier": jnp.asarray(classifier_nonfinite, jnp.float32),
        "guard/nonfinite_grad": count_nonfinite([jnp.asarray(g, jnp.float32) for g in grad_norms]),
        "guard/nonfinite_state": count_nonfinite(new_state),
    }


def normalized_score(returns, expert_score, random_score):
    """(returns - random) / (expert - random): 1 is the expert, 0 a uniformly random policy."""
    return (returns - random_score) / (expert_score - random_score)


def iterations_to_fraction(eval_return, eval_iteration, fraction, expert_score, random_score):
    """First evaluated iteration whose normalised score reaches `fraction`; -1 if never.

    `eval_return` `[..., E]` (any leading axes, e.g. seeds) and `eval_iteration` `[E]` or alike;
    returns `[...]`."""
    reached = normalized_score(eval_return, expert_score, random_score) >= fraction
    iteration = jnp.broadcast_to(jnp.asarray(eval_iteration), reached.shape)
    first = jnp.take_along_axis(iteration, jnp.argmax(reached, axis=-1)[..., None], axis=-1)[..., 0]
    return jnp.where(jnp.any(reached, axis=-1), first, -1)


CONVERGENCE_FRACTIONS = (0.9, 0.95)  # of the expert's normalised score


def convergence(eval_return, eval_iteration, expert_score, random_score) -> dict:
    """The convergence metric: `{"iterations_to_90": ..., "iterations_to_95": ...}`, the first
    evaluated iteration reaching each of `CONVERGENCE_FRACTIONS` (`iterations_to_fraction`, shapes
    alike: `[..., E] -> [...]`, -1 if never)."""
    return {f"iterations_to_{int(f * 100)}": iterations_to_fraction(eval_return, eval_iteration, f, expert_score,
                                                                     random_score)
            for f in CONVERGENCE_FRACTIONS}


def make_train(config: TrainConfig, env, mesh: jax.sharding.Mesh | None = None):
    """A pure `train(key, expert=None) -> (TrainState, metrics)` running `config.num_iterations`
    iterations; `expert` as in `make_trainer` (`expert_data(demos, env)`, None for method "rl").

    `mesh`: shard the env batch over its devices (see `make_trainer`, `docs/devices.md`).

    `metrics["train"]` holds per-iteration arrays `[num_iterations]`, `metrics["eval"]` the
    evaluations `[num_iterations // eval_every]`, and `metrics["convergence"]` the first evaluated
    iteration reaching 90% and 95% of the expert's normalised score (-1 if never).
    """
    trainer = make_trainer(config, env, mesh)

    def train(key, expert: ExpertData | None = None):
        state, metrics = trainer.run(trainer.init(key), config.num_iterations // config.eval_every, expert)
        evals = metrics["eval"]
        metrics["convergence"] = convergence(evals["eval/return_mean"], evals["eval/iteration"], config.expert_score,
                                             config.random_score)
        return state, metrics

    return train
