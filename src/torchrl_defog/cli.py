"""``defog`` command line: one subcommand per module.

Each entry of ``SUBCOMMANDS`` names a module that defines ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``; heavy imports belong inside ``run`` so that
``defog --help`` stays fast. Adding a subcommand is one line here; its options need help text
(``tests/test_cli_help.py`` walks every parser), and the defaults are shown by :class:`HelpFormatter`.

SIGTERM stops every command as Ctrl-C does (:mod:`torchrl_defog.interrupt`): a training saves its
checkpoint after the step under way, and the command prints how to continue and exits with 143
(130 after Ctrl-C).
"""
from __future__ import annotations

import argparse
import importlib
import sys

#: in the order a user meets them
SUBCOMMANDS: dict[str, str] = {
    "quickstart": "torchrl_defog.quickstart",
    "collect": "torchrl_defog.datasets.collect_cmd",
    "train": "torchrl_defog.trainers.train_cmd",
    "eval": "torchrl_defog.eval.eval_cmd",
    "plot": "torchrl_defog.eval.plot_cmd",
    "render": "torchrl_defog.eval.render_cmd",
    "dynamics": "torchrl_defog.trainers.dynamics_cmd",
    "export": "torchrl_defog.deploy.export_cmd",
    "remote": "torchrl_defog.deploy.remote_cmd",
    "convert": "torchrl_defog.convert",
    "ars": "torchrl_defog.datasets.ars_cmd",
}


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Appends ``(default: X)`` to an option's help, unless the help already says what the default
    is (``default: ...`` in its text), the option is a flag (off unless given), positional or
    required, or its default is None (the help then says in words, ``default: ...``, what happens
    without it)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if ("default:" in text.lower() or "%(default)" in text or action.nargs == 0 or not action.option_strings
                or action.required or action.default is None or action.default is argparse.SUPPRESS):
            return text
        default = action.default
        if isinstance(default, (list, tuple)):
            default = " ".join(str(x) for x in default) if default else "none"
        return f"{text.rstrip('.')} (default: {str(default).replace('%', '%%')})"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="defog", description="DeFog (Decision Transformer under Random Frame Dropping)",
        epilog="Start with `defog quickstart` (the main job, end to end); `defog COMMAND --help` explains each.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module_name in SUBCOMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.HELP, description=module.HELP, formatter_class=HelpFormatter)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    from .errors import InputError, LockedError
    from .interrupt import exit_code, sigterm_as_interrupt

    args = build_parser().parse_args(argv)
    with sigterm_as_interrupt():
        try:
            return int(args._run(args) or 0)
        except (InputError, LockedError) as err:  # a bad checkpoint / dataset, a busy run: one line
            print(f"defog {args.command}: error: {err}", file=sys.stderr)
            return 2
        except KeyboardInterrupt as err:  # Ctrl-C / SIGTERM where the command saves nothing of its own
            print(f"defog {args.command}: interrupted", file=sys.stderr)
            return exit_code(err)


if __name__ == "__main__":
    sys.exit(main())
