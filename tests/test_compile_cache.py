"""The persistent compilation cache that ``import mrrd_jax`` turns on (mrrd_jax.compile_cache)."""

import subprocess
import sys
from pathlib import Path

from mrrd_jax.compile_cache import ENV_VAR, cache_dir


def test_cache_folder_default_override_and_opt_out(tmp_path):
    assert cache_dir({"XDG_CACHE_HOME": str(tmp_path)}) == tmp_path / "mrrd_jax" / "xla"
    assert cache_dir({}) == Path.home() / ".cache" / "mrrd_jax" / "xla"
    assert cache_dir({ENV_VAR: str(tmp_path / "mine")}) == tmp_path / "mine"
    for off in ("off", "0", "false", "No", "none"):
        assert cache_dir({ENV_VAR: off}) is None


def _jax_cache_dir_after_import(env: dict, import_jax_first: bool) -> str:
    code = ("import jax, mrrd_jax" if import_jax_first else "import mrrd_jax, jax") + \
        "; print(jax.config.jax_compilation_cache_dir)"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return out.stdout.strip().splitlines()[-1]


def test_importing_the_package_sets_the_cache_unless_told_otherwise(tmp_path):
    import os

    base = {k: v for k, v in os.environ.items() if k not in (ENV_VAR, "JAX_COMPILATION_CACHE_DIR")}
    base["JAX_PLATFORMS"] = "cpu"
    mine = {**base, ENV_VAR: str(tmp_path / "c")}
    assert _jax_cache_dir_after_import(mine, import_jax_first=False) == str(tmp_path / "c")
    assert _jax_cache_dir_after_import(mine, import_jax_first=True) == str(tmp_path / "c")  # set through jax.config
    assert _jax_cache_dir_after_import({**base, ENV_VAR: "off"}, import_jax_first=False) == "None"
    # a folder the user already gave JAX wins
    users = {**mine, "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "user")}
    assert _jax_cache_dir_after_import(users, import_jax_first=True) == str(tmp_path / "user")
