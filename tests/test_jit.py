"""The compile notices: numba compiling one of the package's kernels is told, once per compile."""

import logging

import pytest

from agv_rl import jit
from agv_rl.cli import _notices_on_stderr

pytestmark = pytest.mark.skipif(jit.NUMBA is None, reason="numba is not installed")


def _fresh_kernel(module: str):
    """A function of ``module`` that numba has never compiled (no disk cache: a new object)."""

    def doubled(x):  # type: ignore[no-untyped-def]
        return 2 * x

    doubled.__module__ = module
    return jit.NUMBA.njit(doubled)


def test_compiling_a_package_kernel_is_told_with_its_time(caplog):
    with caplog.at_level(logging.INFO, logger="agv_rl.jit"):
        kernel = _fresh_kernel("agv_rl.probe")
        assert kernel(3) == 6
        assert kernel(4) == 8  # compiled: nothing more to tell
    messages = [record.getMessage() for record in caplog.records]
    assert len(messages) == 2
    assert messages[0].startswith("compiling agv_rl.probe.doubled with numba (once per install")
    assert messages[1].startswith("compiled agv_rl.probe.doubled in ") and messages[1].endswith(" s")


def test_other_packages_compiles_are_not_told(caplog):
    with caplog.at_level(logging.INFO, logger="agv_rl.jit"):
        assert _fresh_kernel("someone_else")(3) == 6
    assert caplog.records == []


def test_the_cli_shows_the_notices_on_stderr_for_one_command(capsys):
    with _notices_on_stderr():
        _fresh_kernel("agv_rl.probe")(1)
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and err[0].startswith("agv-rl: compiling agv_rl.probe.doubled")
    _fresh_kernel("agv_rl.probe")(1)  # after the command: the logger is quiet again
    assert capsys.readouterr().err == ""


def test_a_function_of_no_module_compiles_and_is_not_told(caplog):
    """The listener hears every compile in the process; one made by exec has no module."""
    namespace: dict = {}
    exec("def tripled(x):\n    return 3 * x\n", namespace)
    function = namespace["tripled"]
    function.__module__ = None
    with caplog.at_level(logging.INFO, logger="agv_rl.jit"):
        assert jit.NUMBA.njit(function)(2) == 6
    assert caplog.records == []
