"""``defog --help`` and every ``defog COMMAND --help``: each option explains itself and its default."""
import argparse
import re

import pytest

from torchrl_defog.cli import SUBCOMMANDS, HelpFormatter, build_parser


def _subparsers(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices
    raise AssertionError("defog has no subcommands")


def _help_of(parser, action) -> str:
    """The option's help as ``--help`` prints it (defaults filled in by the formatter)."""
    formatter = parser._get_formatter()
    return formatter._expand_help(action) if action.help else ""


def _walk():
    parser = build_parser()
    for name, sub in _subparsers(parser).items():
        for action in sub._actions:
            if not isinstance(action, argparse._HelpAction):
                yield name, sub, action


def test_the_tree_is_walked():
    names = {name for name, _, _ in _walk()}
    assert names == set(SUBCOMMANDS)
    assert sum(1 for _ in _walk()) > 100  # train alone has one option per config field


@pytest.mark.parametrize("name", list(SUBCOMMANDS))
def test_every_option_has_help_and_shows_its_default(name):
    parser = _subparsers(build_parser())[name]
    assert parser.formatter_class is HelpFormatter
    missing, no_default = [], []
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        label = "/".join(action.option_strings) or action.dest
        text = _help_of(parser, action)
        if not text.strip() or text is argparse.SUPPRESS:
            missing.append(label)
            continue
        is_flag, positional = action.nargs == 0, not action.option_strings
        if not (is_flag or positional or action.required) and "default:" not in text.lower():
            no_default.append(f"{label}: {text!r}")
    assert not missing, f"defog {name}: options without help: {missing}"
    assert not no_default, f"defog {name}: options whose help shows no default: {no_default}"


@pytest.mark.parametrize("name", list(SUBCOMMANDS))
def test_every_choice_is_listed_in_the_help(name):
    parser = _subparsers(build_parser())[name]
    text = parser.format_help()
    for action in parser._actions:
        for choice in action.choices or ():
            assert re.search(rf"(?<![\w-]){re.escape(str(choice))}(?![\w-])", text), (name, action.dest, choice)


def test_the_defaults_are_the_parsers_own():
    parser = _subparsers(build_parser())["quickstart"]
    text = " ".join(parser.format_help().split())
    assert "(default: runs/quickstart)" in text and "(default: 0,0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8,0.9)" in text
    assert "--num-threads N" in text and "(default: 1)" in text
    train = " ".join(_subparsers(build_parser())["train"].format_help().split())
    assert "Main-stage gradient steps. Default: the preset's (hopper-medium-small: 3000)" in train


def test_commands_are_listed_in_the_order_a_user_needs_them():
    text = build_parser().format_help()
    order = [m.group(1) for m in re.finditer(r"^    (\w+)", text, re.M)]
    assert order[:6] == ["quickstart", "collect", "train", "eval", "plot", "render"], order
    assert set(order) == set(SUBCOMMANDS)


def test_collect_names_every_level_it_accepts():
    from torchrl_defog.datasets.registry import ATARI_LEVELS, LEVELS

    parser = _subparsers(build_parser())["collect"]
    for text in (parser.description, parser.format_help()):
        for level in set(LEVELS) | set(ATARI_LEVELS):
            assert level in text, level


def test_the_formatter_shows_a_default_once():
    p = argparse.ArgumentParser(formatter_class=HelpFormatter)
    p.add_argument("--a", default=3, help="a number.")
    p.add_argument("--b", default=None, help="b (default: computed)")
    p.add_argument("--c", default="x", help="c (default: %(default)s)")
    p.add_argument("--flag", action="store_true", help="a flag")
    p.add_argument("--rates", nargs="+", type=float, default=[0.1, 0.5], help="rates")
    text = " ".join(p.format_help().split())
    assert "a number (default: 3)" in text and "b (default: computed)" in text and text.count("default") == 4
    assert "c (default: x)" in text and "rates (default: 0.1 0.5)" in text and "a flag" in text
