"""Expert demonstrations: the in-memory `Demos` container and the `.npz` file format.

A `Demos` holds K whole trajectories of an expert, padded to a common length `T_max`, in
trajectory-major arrays (`[K, T_max, ...]`; not the time-major `[T, B, ...]` of rollouts, since
demonstrations are indexed by trajectory: split, sampled and replayed whole).

Step t of trajectory k is the pair `(obs[k, t], actions[k, t])`: the observation the expert saw and
the action it then took. The observation after the last action is not stored. Steps
`t >= lengths[k]` are padding: zeros in `obs` and `actions`, zero in `mask`.

The file format is specified in `docs/demos-format.md`; `load_demos` checks every part of it and
raises `DemoFormatError` naming the file, the field, what was expected and what was found.

Everything here is host-side numpy. A `Demos` is a pytree (its metadata is static), so
`jax.device_put(demos)` or passing it to a jitted function works.

Every name is imported from here (`simile_jax.data.load_demos`); the modules behind them:

    format       the constants of the format, `DemoFormatError`, `Metadata`, `make_metadata`
    validation   the format's checks, one function per part (metadata, dtypes, ranks, shapes, lengths,
                 padding, values, task)
    demos        `Demos`, `validate_demos`, `check_fits`, `demos_from_arrays`, `train_test_split`,
                 `split_indices`, `expert_stats` (`STD_OFFSET`)
    files        `save_demos`, `load_demos`
    simile_jax.envs.gym_native  `from_gymnasium`, beside the gymnasium adapter
"""

from simile_jax.data.demos import (
    STD_OFFSET,
    Demos,
    check_fits,
    demos_from_arrays,
    expert_stats,
    split_indices,
    train_test_split,
    validate_demos,
)
from simile_jax.data.files import load_demos, save_demos
from simile_jax.data.format import (
    ARRAY_KEYS,
    FILE_KEYS,
    FORMAT_VERSION,
    METADATA_FIELDS,
    SUPPORTED_FORMAT_VERSIONS,
    DemoFileNotFoundError,
    DemoFormatError,
    Metadata,
    make_metadata,
)
from simile_jax.envs.gym_native import from_gymnasium

__all__ = [
    "ARRAY_KEYS",
    "FILE_KEYS",
    "FORMAT_VERSION",
    "METADATA_FIELDS",
    "STD_OFFSET",
    "SUPPORTED_FORMAT_VERSIONS",
    "DemoFileNotFoundError",
    "DemoFormatError",
    "Demos",
    "Metadata",
    "check_fits",
    "demos_from_arrays",
    "expert_stats",
    "from_gymnasium",
    "load_demos",
    "make_metadata",
    "save_demos",
    "split_indices",
    "train_test_split",
    "validate_demos",
]
