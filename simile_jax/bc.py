"""Behavioural cloning: maximum likelihood of the expert's actions, MLP or LSTM policy.

The MLP fits `pi(a_t | s_t)` on minibatches of steps; the LSTM fits `pi(a_t | s_t, history)` on
whole trajectories, time-major `[T_max, K]`, so it sees each episode from its start. Observations
are normalised by the train split's statistics, which the returned policy keeps. Early stopping:
the held-out negative log-likelihood on the test split is measured every `eval_every` steps and
the parameters with the best one are returned.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp
import optax

from simile_jax import checks, data, networks, normalizer, rollout, switches


def _static(default):
    return flax.struct.field(pytree_node=False, default=default)


@flax.struct.dataclass
class BCConfig:
    policy: switches.Torso = _static("mlp")
    hidden_size: int = _static(100)  # units per layer / LSTM units
    num_steps: int = _static(2000)  # optimiser steps
    batch_size: int = _static(128)  # steps per minibatch (MLP); the LSTM uses all train trajectories
    eval_every: int = _static(50)  # optimiser steps between held-out evaluations
    eval_episodes: int = _static(16)  # final evaluation episodes on the true reward
    learning_rate: float = 1e-3  # Adam


def validate_config(config: BCConfig) -> None:
    """Raises ValueError naming the field for an impossible configuration."""
    switches.check("policy", config.policy, switches.Torso)
    for name in ("hidden_size", "num_steps", "batch_size", "eval_every", "eval_episodes"):
        value = getattr(config, name)
        if not checks.is_count(value):
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    if config.num_steps % config.eval_every:
        raise ValueError(f"num_steps ({config.num_steps}) must be a multiple of eval_every ({config.eval_every}), "
                         f"the optimiser steps between held-out evaluations")
    if isinstance(config.learning_rate, (int, float)) and not config.learning_rate > 0:
        raise ValueError(f"learning_rate must be > 0, got {config.learning_rate}")


class Sequences(flax.struct.PyTreeNode):
    """Demonstrations time-major for the policy: obs [T, K, O] (normalised), action, prev_action, reset, mask [T, K]."""

    obs: jax.Array
    action: jax.Array
    prev_action: jax.Array
    reset: jax.Array
    mask: jax.Array


def to_sequences(demos, stats: normalizer.RunningStats) -> Sequences:
    """Trajectory-major `Demos` (`simile_jax.data`) as time-major, normalised policy inputs."""
    obs = jnp.swapaxes(normalizer.normalize(stats, jnp.asarray(demos.obs)), 0, 1)
    action = jnp.swapaxes(jnp.asarray(demos.actions), 0, 1)
    prev_action = jnp.concatenate([jnp.zeros_like(action[:1]), action[:-1]], axis=0)
    mask = jnp.swapaxes(jnp.asarray(demos.mask, jnp.float32), 0, 1)
    reset = jnp.zeros_like(mask).at[0].set(1.0)
    return Sequences(obs, action, prev_action, reset, mask)


def draw_steps(key, mask: jax.Array, batch_size: int) -> jax.Array:
    """`[batch_size]` flat indices into `mask` (`[T, K]`, 1 on real steps), uniform over the real steps,
    with replacement."""
    flat_mask = mask.reshape(-1)
    return jax.random.choice(key, flat_mask.shape[0], (batch_size,), p=flat_mask / flat_mask.sum())


def minibatch_nll(policy, params, seq: Sequences, key, batch_size: int):
    """Mean NLL of a feed-forward `policy` on `batch_size` real steps of `seq`, drawn uniformly with replacement.

    Only the drawn steps go through the network (a [1, batch_size] sequence), so one step costs the
    same whatever the number of demonstrations.
    """
    idx = draw_steps(key, seq.mask, batch_size)

    def pick(x):  # [T, K, ...] -> [1, batch_size, ...]
        return x.reshape((-1,) + x.shape[2:])[idx][None]

    d = policy.sequence(params, policy.initial_carry(batch_size), pick(seq.obs), pick(seq.prev_action),
                        pick(seq.reset))
    return -jnp.mean(policy.distribution.log_prob(d, pick(seq.action)))


class BCData(flax.struct.PyTreeNode):
    """What BC trains on: the train and test splits as `Sequences`, normalised by `stats` (the train split's)."""

    train: Sequences
    test: Sequences
    stats: normalizer.RunningStats


def make_bc(config: BCConfig, env, train_demos, test_demos):
    """`(policy, train)`: a pure `train(key, data=None) -> ((params, obs_stats), metrics)` for
    behavioural cloning.

    `data` is the demonstrations as `BCData` (`train.data` holds them). Left out, they are closed
    over and so embedded in the compiled program as constants; pass `train.data` as an argument
    under `jit` (`vmap` it with `in_axes=None`) to keep the program small (see `train.py`).
    """
    validate_config(config)
    train_demos = data.check_fits(train_demos, env, source="make_bc's train_demos")
    test_demos = data.check_fits(test_demos, env, source="make_bc's test_demos")
    policy = networks.make_policy(config.policy, env.observation_size, env.action_size, env.discrete,
                                  config.hidden_size)
    stats = normalizer.update_stats(normalizer.init_stats(env.observation_size), jnp.asarray(train_demos.obs),
                                    jnp.asarray(train_demos.mask))
    default_data = BCData(to_sequences(train_demos, stats), to_sequences(test_demos, stats), stats)
    optimizer = optax.adam(config.learning_rate)
    dist = policy.distribution

    def nll(params, seq: Sequences):
        d = policy.sequence(params, policy.initial_carry(seq.obs.shape[1]), seq.obs, seq.prev_action, seq.reset)
        return -jnp.sum(dist.log_prob(d, seq.action) * seq.mask) / jnp.maximum(jnp.sum(seq.mask), 1.0)

    def loss(params, key, train_seq):
        if policy.recurrent:
            return nll(params, train_seq)
        return minibatch_nll(policy, params, train_seq, key, config.batch_size)

    def train(key, data: BCData | None = None):
        data = default_data if data is None else data
        key_init, key_steps, key_eval = jax.random.split(key, 3)
        params = policy.init(key_init)

        def block(carry, key_block):
            params, opt_state, best_params, best_nll = carry

            def one_step(carry, key_step):
                params, opt_state = carry
                value, grads = jax.value_and_grad(loss)(params, key_step, data.train)
                updates, opt_state = optimizer.update(grads, opt_state, params)
                return (optax.apply_updates(params, updates), opt_state), value

            (params, opt_state), train_nll = jax.lax.scan(one_step, (params, opt_state),
                                                          jax.random.split(key_block, config.eval_every))
            test_nll = nll(params, data.test)
            better = test_nll < best_nll
            best_params = jax.tree.map(lambda new, old: jnp.where(better, new, old), params, best_params)
            best_nll = jnp.where(better, test_nll, best_nll)
            return (params, opt_state, best_params, best_nll), {"train_nll": train_nll[-1], "test_nll": test_nll}

        num_blocks = config.num_steps // config.eval_every
        carry = (params, optimizer.init(params), params, jnp.inf)
        (_, _, best, best_nll), curve = jax.lax.scan(block, carry, jax.random.split(key_steps, num_blocks))
        returns = rollout.evaluate(env, policy, best, data.stats, key_eval, config.eval_episodes)
        # the same episodes' starts, acting on the mean action: BC's fitted noise can cost much of its return
        mean_action = rollout.evaluate(env, policy, best, data.stats, key_eval, config.eval_episodes,
                                       deterministic=True)
        metrics = {"curve": curve, "best_test_nll": best_nll,
                   "eval/return_mean": jnp.mean(returns), "eval/return_std": jnp.std(returns),
                   "eval/mean_action_return_mean": jnp.mean(mean_action)}
        return (best, data.stats), metrics

    train.data = default_data
    return policy, train
