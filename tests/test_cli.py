import subprocess
import sys

import pytest

from jaxvs import cli


def test_no_command_prints_help_and_exits_2(capsys):
    assert cli.main([]) == 2
    assert "usage" in capsys.readouterr().err


def test_unknown_command_exits_2():
    with pytest.raises(SystemExit) as e:
        cli.main(["no-such-command"])
    assert e.value.code == 2


def test_console_script_version():
    out = subprocess.run([sys.executable, "-m", "jaxvs", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.startswith("jaxvs ")


@pytest.mark.parametrize("name", sorted(cli._NOT_BUILT))
def test_unbuilt_commands_say_so(name, capsys):
    assert cli.main([name]) == 2
    assert "not built yet" in capsys.readouterr().err
