"""A run's `TrainConfig`, assembled in one place from the task's defaults (`methods.TASK_DEFAULTS`),
a method's switches and the caller's overrides: `config_for` for imitation (and TRPO sweeps),
`expert_config` for `simile-jax expert`.
"""

from __future__ import annotations

import jax

from simile_jax import expert, methods, train


def _task_defaults(task: str) -> methods.TaskDefaults:
    if task not in methods.TASK_DEFAULTS:
        raise ValueError(f"unknown task {task!r}; expected one of {', '.join(methods.TASK_DEFAULTS)}")
    return methods.TASK_DEFAULTS[task]


def random_score_of(env, demos) -> float:
    """The random policy's mean true return: from the demos' metadata, else measured on `env`."""
    if "random_score_mean" in demos.metadata:
        return float(demos.metadata["random_score_mean"])
    return expert.random_score(env, jax.random.key(0))[0]


def config_for(task: str, method: str, env, demos, **overrides) -> train.TrainConfig:
    """The TrainConfig of `method` on `task` with the task's defaults and `overrides` (None: the default).

    An LSTM classifier's window is the task's `simile_window` unless the method's switches or the
    overrides name one."""
    defaults = _task_defaults(task)
    fields = dict(num_envs=defaults.num_envs, rollout_length=defaults.rollout_length,
                  num_iterations=defaults.num_iterations, reward_form=defaults.reward_form,
                  classifier_lr=defaults.classifier_lr)
    switches = methods.method_switches(method)
    fields.update(switches)
    task_window = (fields["classifier"] == "lstm" and "classifier_window" not in switches
                   and overrides.get("classifier_window") is None)
    if task_window:
        fields["classifier_window"] = defaults.simile_window
    if demos is not None:
        fields["expert_score"] = float(demos.metadata["expert_score_mean"])
        fields["random_score"] = random_score_of(env, demos)
    fields.update({k: v for k, v in overrides.items() if v is not None})
    window, rollout = defaults.simile_window, fields["rollout_length"]
    if task_window and window and rollout % window:  # what the caller did not choose gets its own message
        raise ValueError(f"{task}'s LSTM classifier reads {window}-step windows (methods.TASK_DEFAULTS, "
                         f"simile_window), which do not divide the rollout length {rollout}; pass a classifier "
                         f"window that does (--classifier-window), or 0 for the whole rollout")
    return train.TrainConfig(**fields)


def expert_config(task: str, policy: str = "mlp", num_iterations: int | None = None, num_envs: int | None = None,
                  rollout_length: int | None = None, eval_every: int | None = None,
                  max_kl: float = 0.01) -> train.TrainConfig:
    """The TrainConfig of an expert of `task`: TRPO on the true reward (method "rl") with a `policy` ("mlp" or
    "lstm") network. What is None takes the task's default: `expert_iterations` iterations, rounded up to a
    multiple of `eval_every` (default min(10, iterations)), and the task's envs and rollout length. Nothing else
    of the task's defaults (its reward form and classifier rate mean nothing without a classifier)."""
    defaults = _task_defaults(task)
    iterations = num_iterations or defaults.expert_iterations
    eval_every = eval_every or max(1, min(10, iterations))
    iterations = -(-iterations // eval_every) * eval_every
    return train.TrainConfig(method="rl", policy=policy, num_envs=num_envs or defaults.num_envs,
                             rollout_length=rollout_length or defaults.rollout_length, num_iterations=iterations,
                             eval_every=eval_every, max_kl=max_kl)


def config_dict(config) -> dict:
    """A config dataclass as JSON-ready values: traced float leaves become Python floats."""
    return {k: (v if isinstance(v, (str, int, float, bool)) else float(v)) for k, v in vars(config).items()}

