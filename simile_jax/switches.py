"""The string switches of `train.TrainConfig`, each declared once as a `Literal`, and their one check.

A switch's values are `typing.get_args` of its type, e.g. `get_args(Torso) == ("mlp", "lstm")`;
`train.validate_config` checks every `Literal` field of a config with `check`, and the command line
offers the same values. No jax here, so the command line's parser imports it cheaply.
"""

from __future__ import annotations

from typing import Literal, get_args

# what each means: the fields of train.TrainConfig
Method = Literal["rl", "gail", "irl"]
Torso = Literal["mlp", "lstm"]
Fusion = Literal["none", "adaboost"]
FusionReward = Literal["alpha", "uniform"]
FusionAlphas = Literal["sequential", "independent", "greedy"]
RewardTiming = Literal["after-update", "before-update"]
RewardForm = Literal["positive", "negative"]
ExpertBatch = Literal["windows", "steps"]


def check(name: str, value, switch) -> None:
    """ValueError naming `name` and the valid values unless `value` is one of the `Literal` `switch`'s."""
    values = get_args(switch)
    if value not in values:
        raise ValueError(f"unknown {name} {value!r}; expected one of {values}")
