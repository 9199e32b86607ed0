"""The typed stub of the extension (``fieldray/_native.pyi``) against the
module it describes, and its shipping in the installed package.

``mypy.stubtest`` imports ``fieldray._native`` and compares it with the stub:
every name the module exposes is in the stub (and the reverse), functions and
methods have the runtime's parameter names, kinds and defaults, properties
are properties, classes are ``@final`` where they cannot be subclassed, and
``__all__`` agrees. The types of results are checked by ``stub_usage.py``,
type-checked here with ``mypy --strict`` and run.
"""

import importlib.util
import pathlib
import subprocess
import sys

import pytest

import fieldray
import stub_usage

PACKAGE = pathlib.Path(fieldray.__file__).parent
HERE = pathlib.Path(__file__).parent


def _need_mypy() -> None:
    if importlib.util.find_spec("mypy") is None:
        pytest.skip("mypy is not installed (pip install '.[test]' installs it)")


def _run(args, cwd):
    # In a scratch directory: mypy's cache goes there, and no configuration
    # file or source tree there can shadow the installed package.
    return subprocess.run([sys.executable, "-m", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=600)


def test_stub_and_marker_ship_with_the_package():
    # PEP 561: the stub next to the extension, and py.typed so type checkers
    # read the installed package at all.
    assert (PACKAGE / "_native.pyi").is_file()
    assert (PACKAGE / "py.typed").is_file()


def test_stubtest(tmp_path):
    _need_mypy()
    r = _run(["mypy.stubtest", "fieldray._native"], tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr


def test_stub_and_its_usage_type_check(tmp_path):
    _need_mypy()
    # The source tree's stub (the installed one is the same file, see above):
    # given a file inside site-packages, mypy would take site-packages for a
    # source root and refuse the modules there that shadow its own. Only the
    # two files are checked; the package's own modules are followed silently.
    source = HERE.parent / "python" / "fieldray" / "_native.pyi"
    stub = source if source.is_file() else PACKAGE / "_native.pyi"
    r = _run(["mypy", "--strict", "--follow-imports=silent", str(stub),
              str(HERE / "stub_usage.py")], tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr


def test_usage_runs():
    # The result types the stub states, checked at run time.
    stub_usage.main()
