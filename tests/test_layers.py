"""The packages are layered: ``f16_env`` <- ``estimators`` <- ``agents`` <- ``benchmarks``.

The environment must be usable without its estimators, controllers or benchmarks (and their
dependencies), so importing any module of ``f16_env`` may not import a module of a higher layer.
"""
import pkgutil
import subprocess
import sys

import f16_env

HIGHER_LAYERS = ("estimators", "agents", "benchmarks")


def test_the_env_layer_imports_no_higher_layer():
    modules = ["f16_env"] + [f"f16_env.{info.name}" for info in pkgutil.iter_modules(f16_env.__path__)]
    assert "f16_env.vector_env" in modules and "f16_env.env" in modules
    code = (
        f"import importlib, sys\n"
        f"for name in {modules!r}:\n"
        f"    importlib.import_module(name)\n"
        f"import gymnasium as gym\n"
        f"gym.make('F16Lateral-v0').reset(seed=0)\n"
        f"gym.make_vec('F16Lateral-v0', num_envs=2, vectorization_mode='vector_entry_point').reset(seed=0)\n"
        f"print(sorted({{m for m in sys.modules if m.split('.')[0] in {HIGHER_LAYERS!r}}}))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "[]", f"f16_env imports higher layers: {result.stdout}"

