"""The ``ssao-torch`` entry point: only the named command's module is imported."""

import pytest

from ssao_torch import cli


def test_a_broken_command_does_not_break_the_others(monkeypatch, capsys):
    monkeypatch.setitem(cli.COMMANDS, "broken", ("ssao_torch.no_such_module", "a command whose module is missing"))
    with pytest.raises(SystemExit) as exit_:
        cli.main(["eval", "--help"])
    assert exit_.value.code == 0 and "--scenes" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    assert "a command whose module is missing" in capsys.readouterr().out
    with pytest.raises(ModuleNotFoundError):
        cli.main(["broken"])


def test_unknown_command_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["nope"])
    assert exit_.value.code == 2 and "invalid choice" in capsys.readouterr().err
