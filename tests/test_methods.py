"""The named methods keep their TrainConfig switches: `tests/method_switches.json` holds every
method's switches as they were written out one by one, before the variants were derived from their
family's base (issue 40)."""

import json
from pathlib import Path

import pytest

from simile_jax import methods, train

SNAPSHOT = Path(__file__).parent / "method_switches.json"


def test_every_method_keeps_its_switches_and_its_place():
    snapshot = json.loads(SNAPSHOT.read_text())
    for table in ("METHOD_SWITCHES", "RL_SWITCHES"):
        assert [[name, switches] for name, switches in getattr(methods, table).items()] == snapshot[table], table
        for name, switches in snapshot[table]:
            config = train.TrainConfig(**methods.method_switches(name))
            assert config == train.TrainConfig(**switches), name
            train.validate_config(config)


def test_simile_window_by_task_and_method():
    """An LSTM classifier reads the task's `simile_window` (5 on MuJoCo, the whole rollout on the classic
    tasks); a method's own window and the caller's override win; an MLP classifier keeps the rollout."""
    from simile_jax import configs

    window = lambda task, method, **o: configs.config_for(task, method, None, None, **o).classifier_window
    assert window("hopper", "gail+simile") == window("humanoid", "irl+simile") == 5
    assert window("hopper-po", "gail+lstm-classifier") == 5
    assert window("hopper", "gail") == window("hopper", "irl+lstm-policy") == 0
    assert window("hopper", "gail+simile-rollout-window") == window("ant", "irl+simile-rollout-window") == 0
    assert window("cartpole", "gail+simile") == window("mountaincar", "irl+simile") == 0
    assert window("hopper", "gail+simile", classifier_window=10) == 10
    assert window("hopper", "gail+simile", classifier_window=None) == 5
    with pytest.raises(ValueError, match="reads 5-step windows .* do not divide the rollout length 12"):
        window("hopper", "gail+simile", rollout_length=12)
    assert window("hopper", "gail+simile", rollout_length=12, classifier_window=0) == 0
    assert window("hopper", "gail", rollout_length=12) == 0
