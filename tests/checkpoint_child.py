"""`simile-jax ARGS...` in a subprocess of tests/test_checkpoint.py, which kills it at chosen moments.

    python tests/checkpoint_child.py train --env cartpole ... --out DIR

With SIMILE_JAX_TEST_STALL_STEP=N in the environment, the run prints "STALL N" and sleeps once orbax
has finished writing checkpoint step N, before that step's manifest is written: the test kills it
there, which leaves a step whose save did not finish.
"""

import os
import sys
import time

from simile_jax import checkpoint, cli

STALL = os.environ.get("SIMILE_JAX_TEST_STALL_STEP")

if STALL:
    _write_manifest = checkpoint.write_manifest

    def _stalling_write_manifest(step_dir, step):
        if step == int(STALL):
            print(f"STALL {step}", flush=True)
            time.sleep(600)
        return _write_manifest(step_dir, step)

    checkpoint.write_manifest = _stalling_write_manifest

if __name__ == "__main__":
    sys.exit(cli.main(sys.argv[1:]))
