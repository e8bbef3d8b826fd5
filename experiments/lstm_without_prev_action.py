"""A diagnostic: `experiments/sweep.py --method rl+lstm` with the LSTM policy's `a_{t-1}` input zeroed.

SIMILE's policy sees `[s_t, a_{t-1}]` (DESIGN.md). This runs the same sweep with the previous action
replaced by zeros at every step, so the LSTM sees `[s_t, 0]`: the same network and parameter count,
without the previous action. Comparing it with the plain `rl+lstm` sweep (same keys) tells whether
that input is what slows the LSTM policy on the true reward. Only TRPO on the true reward
(`--method rl+lstm`) is allowed, because that method has no classifier, which would also read
`encode_action`. The other arguments are sweep.py's:

    python3 experiments/lstm_without_prev_action.py --task halfcheetah --demos experiments/demos/halfcheetah.npz \
        --method rl+lstm --param cg_damping --values 0.1 --seeds 3 --num-envs 64 --num-iterations 100 \
        --eval-every 25 --out DIR
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax.numpy as jnp  # noqa: E402

from experiments import sweep  # noqa: E402
from simile_jax import networks  # noqa: E402


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if "--method" not in argv or argv[argv.index("--method") + 1:][:1] != ["rl+lstm"]:
        sys.exit("lstm_without_prev_action.py: pass --method rl+lstm (TRPO on the true reward, LSTM policy)")
    encode = networks.encode_action
    networks.encode_action = lambda action, size, discrete: jnp.zeros_like(encode(action, size, discrete))
    try:
        sweep.main(argv)
    finally:
        networks.encode_action = encode


if __name__ == "__main__":
    main()
