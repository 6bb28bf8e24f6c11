import pytest

from torchrl_defog.cli import SUBCOMMANDS, build_parser, main
from torchrl_defog.data.minari import load_dataset


def test_collect_writes_and_reports(tmp_path, capsys):
    rc = main(["collect", "--env", "hopper", "--level", "random", "--steps", "64",
               "--out", str(tmp_path), "--seed", "2"])
    assert rc == 0
    out = capsys.readouterr()
    assert "defog/hopper/random-v0" in out.out
    assert "mean return" in out.out and "normalised score" in out.out
    assert "64 transitions" in out.out
    assert load_dataset(tmp_path / "defog/hopper/random-v0").numel() == 64


def test_collect_errors(tmp_path, capsys):
    assert main(["collect", "--level", "random", "--steps", "0", "--out", str(tmp_path)]) == 2
    assert "`steps` must be a positive integer" in capsys.readouterr().err
    main(["collect", "--level", "random", "--steps", "5", "--out", str(tmp_path),
          "--no-progress"])
    assert main(["collect", "--level", "random", "--steps", "5", "--out", str(tmp_path)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["collect", "--env", "ant"])
    with pytest.raises(SystemExit):
        main(["collect", "--episodes", "3", "--steps", "3"])


def test_every_subcommand_is_registered():
    help_text = build_parser().format_help()
    assert all(name in help_text for name in SUBCOMMANDS)
