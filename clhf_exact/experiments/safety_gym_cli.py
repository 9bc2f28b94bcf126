"""``clhf-exact safety-gym {setup,run,ccpg}``: the Safety-Gymnasium commands, assembled here.

``setup`` and ``run`` are the cost learner's (:mod:`clhf_exact.experiments.safety_gym`), ``ccpg`` is CCPG with PPO
(:mod:`clhf_exact.experiments.safety_gym_figure5`, on :mod:`~clhf_exact.experiments.safety_gym_ccpg`, which builds on
the learner). Registering them in this third module
keeps the dependencies one-way: ``safety_gym_figure5`` → ``safety_gym_ccpg`` → ``safety_gym``, never the reverse.
``python -m clhf_exact.experiments.safety_gym_cli {setup,run,ccpg} ...`` is the same as ``clhf-exact safety-gym ...``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from clhf_exact.experiments.safety_gym import add_learner_commands, add_safety_gym_parser
from clhf_exact.experiments.safety_gym_figure5 import add_ccpg_command


def add_safety_gym_commands(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    """Add ``safety-gym {setup,run,ccpg}`` to a ``clhf-exact`` subparsers object; returns the ``safety-gym`` parser."""
    parser, commands = add_safety_gym_parser(subparsers)
    add_learner_commands(commands)
    add_ccpg_command(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m clhf_exact.experiments.safety_gym_cli {setup,run,ccpg} ...``."""
    parser = argparse.ArgumentParser(prog="python -m clhf_exact.experiments.safety_gym_cli")
    safety = add_safety_gym_commands(parser.add_subparsers(dest="command", required=True))
    # Without the outer "safety-gym" word: parse "setup ..." / "run ..." / "ccpg ..." directly.
    args = safety.parse_args(argv)
    return args.handler(args)


if __name__ == "__main__":
    sys.exit(main())
