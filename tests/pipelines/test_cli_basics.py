"""The CLI contract: --help lists sub-commands, --version, user errors exit 2."""

import subprocess
import sys

from sketch2colab.pipelines import cli


def test_help_lists_subcommands(capsys):
    parser = cli.build_parser()
    help_text = parser.format_help()
    for module in cli.COMMAND_MODULES:
        name = module.__name__.rsplit("cmd_", 1)[1]
        assert name in help_text


def test_version_via_console_script():
    out = subprocess.run([sys.executable, "-m", "sketch2colab.pipelines.cli", "--version"],
                         capture_output=True, text=True, check=True)
    assert out.stdout.strip().startswith("s2c ")


def test_no_command_prints_help_and_returns_2(capsys):
    assert cli.main([]) == 2
    assert "COMMAND" in capsys.readouterr().out


def test_train_stage_names_match_the_registered_stages():
    from sketch2colab.pipelines.cmd_train import STAGE_NAMES
    from sketch2colab.pipelines.training.experiment import STAGES

    assert STAGE_NAMES == tuple(sorted(STAGES))
