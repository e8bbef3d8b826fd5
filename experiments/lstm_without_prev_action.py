"""A diagnostic: `experiments/sweep.py` with the LSTM policy's `a_{t-1}` input zeroed.

SIMILE's policy sees `[s_t, a_{t-1}]` (docs/simile.md). This runs the same sweep with the policy's
previous action replaced by zeros at every step, so the LSTM sees `[s_t, 0]`: the same network and
parameter count, without the previous action. Comparing it with the plain sweep (same keys) tells
whether that input is what slows the LSTM policy. Only the policy loses the input: a discriminator or
reward net still sees the actions of the windows it scores. Any `--method` with an LSTM policy is
allowed (`rl+lstm`, `gail+lstm-policy`, `gail+simile`, ...). The other arguments are sweep.py's:

    python3 experiments/lstm_without_prev_action.py --task halfcheetah --demos experiments/demos/halfcheetah.npz \
        --method rl+lstm --param cg_damping --values 0.1 --seeds 3 --num-envs 64 --num-iterations 100 \
        --eval-every 25 --out DIR
"""

from __future__ import annotations

import functools
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax.numpy as jnp  # noqa: E402

from experiments import sweep  # noqa: E402
from simile_jax import methods, networks  # noqa: E402

LSTM_POLICY_METHODS = tuple(m for m in methods.SWITCHED_METHOD_NAMES if methods.method_switches(m)["policy"] == "lstm")


def without_prev_action(policy: networks.Policy) -> networks.Policy:
    """`policy` with its `a_{t-1}` input zeroed: `networks.encode_action` gives zeros while the
    policy's `step` and `sequence` run (trace), and is itself again outside them."""

    def zeroed(fn):
        @functools.wraps(fn)
        def call(*args, **kwargs):
            encode = networks.encode_action
            networks.encode_action = lambda action, size, discrete: jnp.zeros_like(encode(action, size, discrete))
            try:
                return fn(*args, **kwargs)
            finally:
                networks.encode_action = encode
        return call

    return policy._replace(step=zeroed(policy.step), sequence=zeroed(policy.sequence))


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    method = argv[argv.index("--method") + 1:][:1] if "--method" in argv else []
    if method == [] or method[0] not in LSTM_POLICY_METHODS:
        sys.exit(f"lstm_without_prev_action.py: pass --method with an LSTM policy: {', '.join(LSTM_POLICY_METHODS)}")
    make_policy = networks.make_policy

    def make_policy_without_prev_action(kind, *args, **kwargs):
        policy = make_policy(kind, *args, **kwargs)
        return without_prev_action(policy) if policy.recurrent else policy

    networks.make_policy = make_policy_without_prev_action
    try:
        sweep.main(argv)
    finally:
        networks.make_policy = make_policy


if __name__ == "__main__":
    main()
