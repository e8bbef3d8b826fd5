"""Saving and loading a trained policy: a folder with `policy.json` and an orbax checkpoint.

Layout of a policy folder:
    policy.json   what the policy is: task, network kind and sizes, package version; "prev_action":
                  false for an LSTM policy that reads s_t alone (absent: it reads a_{t-1} too)
    params/       orbax checkpoint of {"params": policy parameters, "obs_stats": normaliser}
    evaluation.json (optional, written by the CLI) true-return statistics
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import jax

import simile_jax
from simile_jax import networks, normalizer

POLICY_FILE = "policy.json"
REQUIRED_FIELDS = ("task", "kind", "hidden_size", "observation_size", "action_size", "discrete")


class PolicyFileError(ValueError):
    """A policy folder that is missing, incomplete or of another task."""


def save_policy(directory, policy_params, obs_stats, *, task: str, kind: str, hidden_size: int,
                observation_size: int, action_size: int, discrete: bool, extra: dict | None = None,
                overwrite: bool = False, prev_action: bool = True) -> Path:
    """Writes the policy to `directory` (created; must not hold a policy already unless `overwrite`).
    `prev_action`: whether an LSTM policy reads a_{t-1} (`networks.make_policy`)."""
    if kind not in networks.TORSOS:
        raise ValueError(f"save_policy: unknown kind {kind!r}; expected one of {networks.TORSOS}")
    directory = Path(directory).absolute()
    if (directory / POLICY_FILE).exists() and not overwrite:
        raise FileExistsError(f"{directory} already holds a policy; choose another folder or remove it first")
    directory.mkdir(parents=True, exist_ok=True)
    meta = {"task": task, "kind": kind, "hidden_size": hidden_size, "observation_size": observation_size,
            "action_size": action_size, "discrete": discrete, "simile_jax_version": simile_jax.__version__}
    if not prev_action:
        meta["prev_action"] = False
    meta.update(extra or {})
    tree = {"params": jax.device_get(policy_params), "obs_stats": jax.device_get(obs_stats)}
    import orbax.checkpoint as ocp  # here, not at the top: ~0.3 s of every run's start-up

    with ocp.StandardCheckpointer() as checkpointer:
        checkpointer.save(directory / "params", tree, force=True)
    tmp = directory / (POLICY_FILE + ".tmp")
    tmp.write_text(json.dumps(meta, indent=2))
    os.replace(tmp, directory / POLICY_FILE)
    return directory


def read_policy_meta(directory) -> dict:
    path = Path(directory) / POLICY_FILE
    if not path.is_file():
        seeds = sorted(Path(directory).glob(f"policies/seed_*/{POLICY_FILE}"))
        hint = (f" (it holds a training run's policies: pass one of them, e.g. {seeds[0].parent})" if seeds else "")
        raise PolicyFileError(f"{directory} is not a policy folder: {POLICY_FILE} is missing{hint}")
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise PolicyFileError(f"{path} is not valid JSON: {err}") from None
    if not isinstance(meta, dict):
        raise PolicyFileError(f"{path} is not a JSON object of policy fields ({', '.join(REQUIRED_FIELDS)})")
    missing = [k for k in REQUIRED_FIELDS if k not in meta]
    if missing:
        raise PolicyFileError(f"{path} is incomplete: it lacks {', '.join(missing)}")
    return meta


def load_policy(directory, task: str | None = None):
    """Returns `(policy, params, obs_stats, meta)` from a folder written by `save_policy`."""
    directory = Path(directory).absolute()
    meta = read_policy_meta(directory)
    if task is not None and meta["task"] != task:
        raise PolicyFileError(f"{directory} holds a policy for {meta['task']!r}, not {task!r}")
    try:
        policy = networks.make_policy(meta["kind"], meta["observation_size"], meta["action_size"],
                                      meta["discrete"], meta["hidden_size"],
                                      prev_action=meta.get("prev_action", True))
        target = {"params": policy.init(jax.random.key(0)),
                  "obs_stats": normalizer.init_stats(meta["observation_size"])}
        import orbax.checkpoint as ocp

        with ocp.StandardCheckpointer() as checkpointer:
            tree = checkpointer.restore(directory / "params", target)
    except Exception as err:  # a missing, truncated or mismatched checkpoint: orbax raises many kinds
        detail = (str(err).strip().splitlines() or [""])[0][:200]
        raise PolicyFileError(f"{directory} does not hold the policy its {POLICY_FILE} describes "
                              f"({type(err).__name__}: {detail})") from err
    return policy, tree["params"], tree["obs_stats"], meta
