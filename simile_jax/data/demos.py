"""The in-memory `Demos` container: building, checking, splitting and summarising it.

A `Demos` holds K whole trajectories of an expert, padded to a common length `T_max`, in
trajectory-major arrays (`[K, T_max, ...]`; not the time-major `[T, B, ...]` of rollouts, since
demonstrations are indexed by trajectory: split, sampled and replayed whole).

Everything here is host-side numpy.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from simile_jax.data.format import FORMAT_VERSION, Metadata, _error, _library_version, _now_iso
from simile_jax.data.validation import _check_spaces, checked_arrays


@flax.struct.dataclass
class Demos:
    """K expert trajectories padded to `T_max` steps (trajectory-major).

    Fields (numpy arrays when built by this module; any array type works as pytree leaves):
      obs: [K, T_max, observation_size] float32, observation at each step; zeros past the length.
      actions: [K, T_max] int32 in `[0, action_size)` (discrete) or [K, T_max, action_size] float32
        (continuous), the action taken after observing `obs`; zeros past the length.
      mask: [K, T_max] float32, 1 on real steps (`t < lengths[k]`), 0 on padding.
      lengths: [K] int32, number of real steps of each trajectory, in `[1, T_max]`.
      returns: [K] float32, true (undiscounted) total reward of each trajectory.
      metadata: static `Metadata` (JSON-able mapping; see `METADATA_FIELDS`).

    Build with `Demos.from_padded`, `demos_from_arrays`, `from_gymnasium` or `load_demos`, which
    validate; the bare constructor does not (it must also accept tracers inside transformations).
    """

    obs: Any
    actions: Any
    mask: Any
    lengths: Any
    returns: Any
    metadata: Metadata = flax.struct.field(pytree_node=False)

    def __post_init__(self):
        if not isinstance(self.metadata, Metadata):
            object.__setattr__(self, "metadata", Metadata(self.metadata))

    def __repr__(self) -> str:
        shapes = ", ".join(
            f"{name}={getattr(getattr(self, name), 'dtype', '?')}{list(np.shape(getattr(self, name)))}"
            for name in ("obs", "actions", "mask", "lengths", "returns")
        )
        return f"Demos(task={self.metadata.get('task')!r}, {shapes})"

    @property
    def num_trajectories(self) -> int:
        """K, the number of trajectories."""
        return int(np.shape(self.obs)[0])

    @property
    def max_length(self) -> int:
        """T_max, the padded length."""
        return int(np.shape(self.obs)[1])

    @property
    def num_steps(self) -> Any:
        """Total number of real steps, `sum(lengths)` (an int; a traced scalar under `jit`)."""
        if isinstance(self.lengths, jax.core.Tracer):
            return jnp.sum(self.lengths)
        return int(np.sum(np.asarray(self.lengths, dtype=np.int64)))

    @property
    def discrete(self) -> bool:
        return bool(self.metadata["discrete"])

    def trajectory(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Unpadded `(obs [L, observation_size], actions [L] or [L, action_size])` of trajectory k."""
        length = int(np.asarray(self.lengths)[k])
        return np.asarray(self.obs)[k, :length], np.asarray(self.actions)[k, :length]

    def take(self, indices: Sequence[int] | np.ndarray, **metadata_updates: Any) -> Demos:
        """The trajectories at `indices` (in that order), padded to the same `T_max`."""
        idx = np.asarray(indices, dtype=np.int64)
        if idx.ndim != 1:
            raise ValueError(f"Demos.take: indices must be 1-D, found shape {idx.shape}")
        pick = lambda x: np.asarray(x)[idx]
        return Demos(
            obs=pick(self.obs),
            actions=pick(self.actions),
            mask=pick(self.mask),
            lengths=pick(self.lengths),
            returns=pick(self.returns),
            metadata=self.metadata.replace(**metadata_updates) if metadata_updates else self.metadata,
        )

    @classmethod
    def from_padded(
        cls,
        obs: Any,
        actions: Any,
        lengths: Any,
        returns: Any,
        metadata: Mapping[str, Any],
        *,
        task: Any = None,
        source: str = "in-memory demonstrations",
    ) -> Demos:
        """Validate padded arrays (shapes as in the class docstring) and build a `Demos`.

        float64 arrays are converted to float32, integer actions/lengths to int32; the mask is
        computed from `lengths`. Raises `DemoFormatError` on any inconsistency (see `load_demos`).
        """
        meta = metadata if isinstance(metadata, Metadata) else Metadata(metadata)
        return _validated(source, obs, actions, lengths, returns, meta, task)


def _validated(
    source: str,
    obs: Any,
    actions: Any,
    lengths: Any,
    returns: Any,
    meta: Metadata,
    task: Any = None,
) -> Demos:
    """Check everything (`validation.checked_arrays`) and return a normalised `Demos` (numpy float32 / int32
    arrays)."""
    return Demos(**checked_arrays(source, obs, actions, lengths, returns, meta, task), metadata=meta)


def validate_demos(demos: Demos, task: Any = None, *, source: str = "in-memory demonstrations") -> Demos:
    """Check an existing `Demos` against the format (and, if given, a task); return it normalised.

    Also checks that `mask` agrees with `lengths`. Raises `DemoFormatError`.
    """
    out = _validated(source, demos.obs, demos.actions, demos.lengths, demos.returns, demos.metadata, task)
    mask = np.asarray(demos.mask)
    if mask.shape != out.mask.shape or not np.array_equal(mask, out.mask):
        raise _error(
            source,
            "mask",
            f"mask [K, T_max] = 1 exactly on steps t < lengths[k] (shape {list(out.mask.shape)})",
            f"a mask of shape {list(mask.shape)} that disagrees with lengths",
            "Build Demos with Demos.from_padded, which computes the mask.",
        )
    return out


def check_fits(demos: Demos, env: Any, *, source: str = "the demonstrations given") -> Demos:
    """`validate_demos(demos)`, and their spaces against `env`'s (observation and action sizes,
    discrete or not; the task name is not compared, so demonstrations serve a renamed or shifted
    copy of their task). What `train.expert_data` and `bc.make_bc` call. Raises `DemoFormatError`."""
    demos = validate_demos(demos, source=source)
    _check_spaces(source, demos.metadata, env)
    return demos


# --------------------------------------------------------------------------------------------------
# Building


def demos_from_arrays(
    obs_list: Sequence[Any],
    action_list: Sequence[Any],
    reward_list: Sequence[Any],
    metadata: Mapping[str, Any],
    *,
    max_length: int | None = None,
) -> Demos:
    """Build `Demos` from per-trajectory arrays, padding them to a common length.

    Args:
      obs_list: K arrays [T_k, observation_size]: the observation at each step.
      action_list: K arrays [T_k] (discrete, integers) or [T_k, action_size] (continuous).
      reward_list: K arrays [T_k]: the true reward of each step; `returns` is their sum
        (accumulated in float64).
      metadata: the required fields of `make_metadata`, except those filled in here when absent:
        `observation_size` (from the arrays), `expert_score_mean` / `expert_score_std` (mean and
        std of the returns), `simile_jax_version`, `created`, `format_version`.
      max_length: T_max; default the longest trajectory.

    Returns:
      validated `Demos`. Raises `DemoFormatError` when the arrays break the format.
    """
    source = "demos_from_arrays"
    if not (len(obs_list) == len(action_list) == len(reward_list)):
        raise ValueError(
            f"{source}: obs_list, action_list and reward_list must have one entry per trajectory; "
            f"found {len(obs_list)}, {len(action_list)} and {len(reward_list)}"
        )
    if len(obs_list) == 0:
        raise _error(source, "obs", "at least one trajectory (K >= 1)", "empty lists")
    obs_arrays = [np.asarray(o) for o in obs_list]
    act_arrays = [np.asarray(a) for a in action_list]
    rew_arrays = [np.asarray(r, dtype=np.float64) for r in reward_list]
    for k, (o, a, r) in enumerate(zip(obs_arrays, act_arrays, rew_arrays, strict=True)):
        if o.ndim != 2:
            raise _error(
                source,
                "obs",
                "each trajectory [T_k, observation_size]",
                f"obs_list[{k}] shape {list(o.shape)}",
            )
        if a.ndim not in (1, 2) or a.shape[0] != o.shape[0] or r.shape != (o.shape[0],):
            raise _error(
                source,
                "actions",
                f"action_list[{k}] with {o.shape[0]} steps and reward_list[{k}] of shape [{o.shape[0]}] "
                "(as obs_list[k])",
                f"actions shape {list(a.shape)}, rewards shape {list(r.shape)}",
            )
    lengths = np.array([o.shape[0] for o in obs_arrays], dtype=np.int64)
    t_max = int(lengths.max()) if max_length is None else int(max_length)
    if (lengths > t_max).any():
        raise _error(
            source, "lengths", f"trajectories of at most max_length = {t_max} steps", f"{lengths.tolist()}"
        )
    obs_sizes = {o.shape[1] for o in obs_arrays}
    if len(obs_sizes) != 1:
        raise _error(
            source, "obs", "the same observation_size in every trajectory", f"sizes {sorted(obs_sizes)}"
        )
    obs_size = obs_sizes.pop()

    def pad(arrays: list[np.ndarray], dtype: Any) -> np.ndarray:
        shapes = {a.shape[1:] for a in arrays}
        if len(shapes) != 1:
            raise _error(source, "actions", "the same action shape in every trajectory", f"{sorted(shapes)}")
        out = np.zeros((len(arrays), t_max, *shapes.pop()), dtype=dtype)
        for k, a in enumerate(arrays):
            out[k, : a.shape[0]] = a
        return out

    obs = pad(obs_arrays, np.result_type(*obs_arrays, np.float32))
    actions = pad(act_arrays, np.result_type(*act_arrays))
    returns = np.array([r.sum() for r in rew_arrays], dtype=np.float64)
    filled = {
        "observation_size": obs_size,
        "expert_score_mean": float(returns.mean()),
        "expert_score_std": float(returns.std()),
        "simile_jax_version": _library_version(),
        "created": _now_iso(),
        "format_version": FORMAT_VERSION,
    }
    meta = Metadata({**filled, **dict(metadata)})
    return _validated(source, obs, actions, lengths, returns, meta)


# --------------------------------------------------------------------------------------------------
# Using demonstrations


def split_indices(
    num_trajectories: int, train_fraction: float = 0.7, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Trajectory indices of the train and test parts (each sorted ascending).

    A permutation of `range(K)` from `np.random.RandomState(seed)` (whose stream numpy keeps fixed
    across versions and platforms); the first `n_train = round(train_fraction * K)` (halves
    rounded up), clipped to `[1, K - 1]`, permuted indices are the train part.
    """
    k = int(num_trajectories)
    if k < 2:
        raise ValueError(f"train_test_split: need at least 2 trajectories to split, found {k}")
    if not 0.0 < train_fraction < 1.0:
        raise ValueError(f"train_test_split: train_fraction must be in (0, 1), found {train_fraction}")
    # round half up (not Python's round-half-even); the epsilon absorbs products that land a hair below a half
    n_train = min(max(math.floor(train_fraction * k + 0.5 + 1e-9), 1), k - 1)
    perm = np.random.RandomState(seed).permutation(k)
    return np.sort(perm[:n_train]), np.sort(perm[n_train:])


def train_test_split(demos: Demos, train_fraction: float = 0.7, seed: int = 0) -> tuple[Demos, Demos]:
    """Split by trajectory into `(train, test)`, deterministically (see `split_indices`).

    Both parts keep `T_max`, the metadata and the original order of their trajectories; their
    metadata gains a `split` field `{"part", "indices", "seed", "train_fraction"}`. Needs K >= 2;
    each part then has at least one trajectory.
    """
    train_idx, test_idx = split_indices(demos.num_trajectories, train_fraction, seed)

    def part(name: str, idx: np.ndarray) -> Demos:
        split = {
            "part": name,
            "indices": idx.tolist(),
            "seed": int(seed),
            "train_fraction": float(train_fraction),
        }
        return demos.take(idx, split=split)

    return part("train", train_idx), part("test", test_idx)


STD_OFFSET = 1e-3  # added to the experts' std of each feature (expert_stats)


def expert_stats(demos: Demos) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std of the observations over real steps (padding excluded), per feature: what the
    classifier normalises the expert's and the policy's steps by (`train.expert_data`).

    Returns:
      `(mean [observation_size], std [observation_size])` float32 numpy; `std` is the population std
      plus `STD_OFFSET` (1e-3), so a feature the experts hold (nearly) constant is scaled by at most
      1,000, not blown up where the policy's steps vary in it.
    """
    obs = np.asarray(demos.obs, np.float32)[np.asarray(demos.mask, bool)]  # [real steps, D]
    return obs.mean(axis=0), obs.std(axis=0) + STD_OFFSET
