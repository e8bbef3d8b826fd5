import os
import shutil
import tempfile

# The suite compiles far more than it runs. XLA's cheapest CPU settings (cheaper, not different, code)
# took the whole suite on the 2-core CPU from 12:29 to 10:54 (benchmarks/NOTES.md); a test that runs
# a long program asks for XLA's default optimisation with `jax.jit(..., compiler_options=OPTIMISED)`.
# XLA's older loop emitters in place of its fusion emitters (the same ops, emitted another way) compile
# the small GAIL+SIMILE iteration of test_train.py in 2.7 s of CPU against 6.5 s, and run it as fast.
FAST_CPU_COMPILE = ("--xla_backend_optimization_level=0", "--xla_llvm_disable_expensive_passes=true",
                    "--xla_cpu_use_fusion_emitters=false")
OPTIMISED = {"xla_backend_optimization_level": 2, "xla_llvm_disable_expensive_passes": False}


def pytest_configure(config):
    config.addinivalue_line("markers", "mjx: MJX (Brax) environment tests; slow to compile on CPU")
    # before JAX starts its CPU backend; child processes inherit it; flags a user set are kept
    flags = os.environ.get("XLA_FLAGS", "")
    extra = [flag for flag in FAST_CPU_COMPILE if flag.split("=")[0] not in flags]
    os.environ["XLA_FLAGS"] = " ".join([flags, *extra]).strip()
    # Many tests build the same small programs again (the checkpoint, reproduce and CLI tests run one
    # tiny grid several times over, some in child processes). A compilation cache for this session,
    # empty at its start and removed at its end, compiles each distinct XLA program once: on the
    # 2-core CPU it took test_train, test_sharding, test_checkpoint and test_cli from 269 s to 222 s
    # and test_reproduce's four runs from 131 s to 35 s (benchmarks/NOTES.md). Tracing is not
    # cached, so the tests that count traces still count them. Under pytest-xdist each worker has a
    # cache of its own, which is why README's command hands out whole files (`--dist loadfile`).
    import jax

    config._xla_cache_dir = tempfile.mkdtemp(prefix="simile-jax-tests-xla-")
    settings = {"jax_compilation_cache_dir": config._xla_cache_dir,
                "jax_persistent_cache_min_compile_time_secs": 0}
    for name, value in settings.items():
        jax.config.update(name, value)
        os.environ[name.upper()] = str(value)  # for the tests' child processes


def pytest_unconfigure(config):
    cache_dir = getattr(config, "_xla_cache_dir", None)
    if cache_dir:
        shutil.rmtree(cache_dir, ignore_errors=True)
