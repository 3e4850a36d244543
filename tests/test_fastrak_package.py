"""The driver stands alone: importing every ``fastrak`` module loads nothing of streamprim."""

from __future__ import annotations

import subprocess
import sys

import fastrak


def test_fastrak_imports_without_streamprim() -> None:
    code = """
import importlib, pkgutil, sys
sys.modules["streamprim"] = None  # any import of streamprim now fails
import fastrak
names = [m.name for m in pkgutil.walk_packages(fastrak.__path__, "fastrak.")]
for name in names:
    importlib.import_module(name)
assert not [m for m in sys.modules if m.startswith("streamprim") and sys.modules[m]]
print(len(names))
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert int(r.stdout) >= 10


def test_one_exception_tree() -> None:
    import fastrak.errors as e

    for name in e.__all__:
        assert issubclass(getattr(e, name), fastrak.FastrakError)
