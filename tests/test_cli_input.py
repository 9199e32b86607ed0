"""The command line with real data as users bring it (issue 15): help that
lists every readable format, a closed pipe, 2-D images, out-of-range options."""

import pytest

from fieldray import io
from fieldray.cli import main


@pytest.mark.parametrize("command", ["render", "info"])
def test_help_lists_every_format_load_reads(command, capsys):
    assert main([command, "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())  # argparse wraps the help text
    assert ".fits" in out
    for ext in io._EXTENSIONS:
        assert ext in out, ext
