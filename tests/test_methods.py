"""The named methods keep their TrainConfig switches: `tests/method_switches.json` holds every
method's switches as they were written out one by one, before the variants were derived from their
family's base (issue 40)."""

import json
from pathlib import Path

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
