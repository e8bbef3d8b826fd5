"""The paper's methods and SIMILE's ablations as named configs, and per-task defaults.

A method is a set of switches on `TrainConfig` (train.py); none is a code path of its own.
SIMILE = LSTM policy + LSTM classifier + AdaBoost fusion of its per-step outputs.
"""

from __future__ import annotations

from typing import NamedTuple

from simile_jax import switches

# Each family's base: its plain method (MLP policy and classifier, no fusion); every variant below is
# its base with the switches it names changed.
_GAIL = dict(method="gail", policy="mlp", classifier="mlp", fusion="none")
_IRL = {**_GAIL, "method": "irl"}
_RL = {**_GAIL, "method": "rl"}
_SIMILE = dict(policy="lstm", classifier="lstm", fusion="adaboost")  # the switches SIMILE turns on

METHOD_SWITCHES: dict[str, dict] = {
    "gail": _GAIL,
    "gail+simile": {**_GAIL, **_SIMILE},
    "irl": _IRL,
    "irl+simile": {**_IRL, **_SIMILE},
    # SIMILE ablations (report (e)): one part at a time
    "gail+lstm-policy": {**_GAIL, "policy": "lstm"},
    "gail+lstm-classifier": {**_GAIL, "classifier": "lstm"},
    "gail+simile-nofusion": {**_GAIL, **_SIMILE, "fusion": "none"},
    "irl+lstm-policy": {**_IRL, "policy": "lstm"},
    "irl+lstm-classifier": {**_IRL, "classifier": "lstm"},
    "irl+simile-nofusion": {**_IRL, **_SIMILE, "fusion": "none"},
    # SIMILE whose AdaBoost fusion makes the classifier's loss but leaves the policy's per-step
    # rewards unweighted (TrainConfig.fusion_reward; docs/simile.md)
    "gail+simile-unweighted": {**_GAIL, **_SIMILE, "fusion_reward": "uniform"},
    "irl+simile-unweighted": {**_IRL, **_SIMILE, "fusion_reward": "uniform"},
    # other readings of SIMILE (issue 38, docs/simile.md), one switch each: alphas that do not depend
    # on the order of the window's steps (TrainConfig.fusion_alphas), ...
    "gail+simile-order-free": {**_GAIL, **_SIMILE, "fusion_alphas": "independent"},
    "gail+simile-greedy": {**_GAIL, **_SIMILE, "fusion_alphas": "greedy"},
    "irl+simile-order-free": {**_IRL, **_SIMILE, "fusion_alphas": "independent"},
    # ... the policy's reward scored before the classifier's update, as GAIL's code does
    # (TrainConfig.reward_timing), ...
    "gail+simile-reward-first": {**_GAIL, **_SIMILE, "reward_timing": "before-update"},
    # ... and the LSTM policy without a_{t-1} (TrainConfig.policy_prev_action)
    "gail+simile-no-prev-action": {**_GAIL, **_SIMILE, "policy_prev_action": False},
    "gail+lstm-policy-no-prev-action": {**_GAIL, "policy": "lstm", "policy_prev_action": False},
    # SIMILE with classifier windows as long as the rollout, whatever the task's `simile_window` (the
    # reading of every SIMILE result before the pilot chose 5 steps on MuJoCo; issue 38)
    "gail+simile-rollout-window": {**_GAIL, **_SIMILE, "classifier_window": 0},
    "irl+simile-rollout-window": {**_IRL, **_SIMILE, "classifier_window": 0},
}
# TRPO on the true reward, MLP or LSTM policy (experts; the policy's learning or cost alone, without
# a classifier): for sweeps and benchmarks, not imitation methods, so not in METHOD_NAMES
RL_SWITCHES: dict[str, dict] = {
    "rl": _RL,
    "rl+lstm": {**_RL, "policy": "lstm"},
    "rl+lstm-no-prev-action": {**_RL, "policy": "lstm", "policy_prev_action": False},
}
TABLE1_METHODS = ("bc", "irl", "irl+simile", "gail", "gail+simile")
METHOD_NAMES = ("bc", "bc+simile") + tuple(METHOD_SWITCHES)
# the names `method_switches` knows: the imitation methods trained by TRPO (BC has no TrainConfig
# switches) and TRPO on the true reward
SWITCHED_METHOD_NAMES = tuple(METHOD_SWITCHES) + tuple(RL_SWITCHES)


class TaskDefaults(NamedTuple):
    """What differs between tasks in the reproduction."""

    num_trajectories: int  # K expert trajectories (the paper's, from the GAIL paper)
    reward_form: switches.RewardForm  # GAIL reward sign: "negative" where episodes end on success
    num_envs: int  # B
    rollout_length: int  # T
    num_iterations: int  # imitation iterations
    expert_iterations: int  # TRPO iterations of the expert on the true reward
    # Discriminator / reward-net Adam learning rate. Acrobot's 1e-4 comes from a sweep on 3 seeds
    # with the old expert windows (experiments/results/acrobot_sweep_classifier_lr*, as committed
    # in 9026d68): at 1e-3 GAIL+SIMILE rose to 0.96 of the expert by iteration 50, then drifted to
    # 0.88; at 1e-4 it ended at 0.98, GAIL at 0.99. MountainCar's, the same way (old windows, 3
    # seeds, 150 iterations): GAIL+SIMILE ended at 0.958 at 1e-4, 0.868 at 3e-4, 0.694 at 1e-3.
    # Both GAIL+SIMILE sweeps rerun with the new windows (2026-12-20, the folders now): MountainCar
    # 1.006 at 1e-4, 1.035 at 3e-4, 0.940 at 1e-3; Acrobot 1e-4 and 3e-4 level over the last five
    # evaluations (0.950 and 0.960), and GAIL's 1e-4 and 1e-3 too (0.963 and 0.947), so 1e-4 stays.
    # The MuJoCo tasks' 1e-4 comes from hopper alone (experiments/results/hopper_classifier_lr_cpu,
    # one seed per run, 64 envs, 250 iterations on the CPU): at 1e-3 the LSTM discriminator told the
    # policy's windows from the expert's almost perfectly and GAIL+SIMILE stayed near a return of
    # 200-330 (3 seeds); at 1e-4 two seeds of three reached 1,197 and 1,721 (GAIL: best 1,546
    # against 612 at 1e-3; IRL and IRL+SIMILE no worse). Not yet checked on the other four.
    classifier_lr: float = 1e-3
    # Steps per window of an LSTM classifier (SIMILE's discriminator or reward net; TrainConfig.
    # classifier_window, 0: the whole rollout). The paper has the agent refer to "a few prior states" and
    # leaves the windows' length open. MuJoCo's 5 comes from the reading pilot at the protocol's batch
    # (issue 38, experiments/REPORT.md section 1b, docs/simile.md): with 50-step windows the recurrent
    # classifier told policy from expert almost perfectly and GAIL+SIMILE stayed below the random policy
    # on halfcheetah (3 seeds, GPU), while 5-step windows learned faster than GAIL there (3 seeds, the
    # CPU's C backend) and were level with it on hopper (3 seeds, GPU). Methods named `*-rollout-window`
    # keep the whole rollout. A method with an MLP classifier ignores this.
    simile_window: int = 0


TASK_DEFAULTS: dict[str, TaskDefaults] = {
    "cartpole": TaskDefaults(10, "positive", 100, 50, 50, 60),
    "acrobot": TaskDefaults(10, "negative", 100, 50, 150, 100, classifier_lr=1e-4),
    "mountaincar": TaskDefaults(10, "negative", 100, 50, 150, 150, classifier_lr=1e-4),
    "ant": TaskDefaults(25, "positive", 4096, 50, 500, 500, classifier_lr=1e-4, simile_window=5),
    "halfcheetah": TaskDefaults(25, "positive", 4096, 50, 500, 500, classifier_lr=1e-4, simile_window=5),
    "hopper": TaskDefaults(25, "positive", 4096, 50, 500, 500, classifier_lr=1e-4, simile_window=5),
    "humanoid": TaskDefaults(240, "positive", 4096, 50, 1500, 1500, classifier_lr=1e-4, simile_window=5),
    "walker2d": TaskDefaults(25, "positive", 4096, 50, 500, 500, classifier_lr=1e-4, simile_window=5),
}
# Partially observed variants (docs/tasks.md) imitate with their task's settings.
TASK_DEFAULTS.update({f"{name}-po": TASK_DEFAULTS[name]
                      for name in ("cartpole", "acrobot", "mountaincar", "hopper", "walker2d")})


def method_switches(name: str) -> dict:
    """The TrainConfig switches of method `name` (an imitation method or one of `RL_SWITCHES`);
    ValueError listing the valid names otherwise."""
    switches = METHOD_SWITCHES.get(name) or RL_SWITCHES.get(name)
    if switches is None:
        what = (f"method {name!r} has no TrainConfig switches (BC is trained by simile_jax.bc)"
                if name in METHOD_NAMES else f"unknown method {name!r}")
        raise ValueError(f"{what}; expected one of {', '.join(SWITCHED_METHOD_NAMES)}")
    return dict(switches)
