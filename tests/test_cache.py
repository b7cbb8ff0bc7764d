"""The persistent compilation cache that the CLI turns on (`enable_compilation_cache`)."""

import os
import subprocess
import sys

import pytest

import pidjax
from pidjax._cache import CACHE_ENV, default_cache_dir


def test_default_dir_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert default_cache_dir() == tmp_path / "pidjax" / "jax"


@pytest.mark.parametrize("off", ["0", "off", "OFF", ""])
def test_env_turns_it_off(monkeypatch, off):
    monkeypatch.setenv(CACHE_ENV, off)
    assert pidjax.enable_compilation_cache() is None


def test_unwritable_dir_is_no_cache(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert pidjax.enable_compilation_cache(blocker / "sub") is None


def test_a_second_process_reads_what_the_first_wrote(tmp_path):
    # A program that holds no host callback (JAX 0.4.31 does not cache those)
    # is written by the first process and read back by the second.
    code = (
        "import jax, jax.numpy as jnp, pidjax, sys;"
        "print(pidjax.enable_compilation_cache(sys.argv[1]));"
        "jax.config.update('jax_persistent_cache_min_compile_time_secs', 0.0);"
        "from jax._src import monitoring;"
        "hits = [];"
        "monitoring.register_event_listener("
        "lambda e, **kw: hits.append(e) if e.endswith('cache_hits') else None);"
        "print(float(jax.jit(lambda x: jnp.sin(x) ** 2 + jnp.cos(x))(0.3)));"
        "print('hits', len(hits))"
    )
    env = {k: v for k, v in os.environ.items() if k != CACHE_ENV}
    runs = [
        subprocess.run(
            [sys.executable, "-c", code, str(tmp_path / "c")],
            capture_output=True, text=True, env=env, timeout=120, check=True,
        ).stdout.split()
        for _ in range(2)
    ]  # fmt: skip
    assert runs[0][0] == str(tmp_path / "c")
    assert any(f.endswith("-cache") for f in os.listdir(tmp_path / "c"))
    assert runs[0][1] == runs[1][1]
    assert runs[0][-1] == "0" and runs[1][-1] == "1"
