"""Command-line plumbing shared by the experiment CLIs: parsing, help, signals, exit codes.

Every CLI (`e1`, `e2`, `grid`, `ablation`) runs its body inside `run_cli`, which
- installs one `nddqn_jax.train.StopSignals` for the whole command, so that Ctrl-C or
  SIGTERM at any moment (building the envs, training, between configurations, during
  the evaluation or the figures) ends with the newest checkpoint kept, a one-line
  `interrupted: ...` that names the `--resume` command, and exit code 130. The body
  calls `session.check(moment)` between its phases; training checks after every chunk.
  A second signal stops at once, with the same message and code.
- maps the other ways a run stops to one line and an exit code: a bad option or input
  (`ValueError`, `FileNotFoundError`, `CheckpointError`) 2, a non-finite loss 3.
  Command-line errors that argparse finds (an unknown option, an invalid choice, a
  missing value) are one line too, with the closest option or choice when one is near
  (`Parser`), instead of the usage block.
- prints warnings as one line (`warning: ...`), without their source line.

What `--resume --out DIR` reads back is `experiments.resume`'s.
"""

from __future__ import annotations

import argparse
import difflib
import sys
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows `(default: X)` only for options that have a real default (not None/False)."""

    def _get_help_string(self, action):
        if action.default is None or action.default is False:
            return action.help
        return super()._get_help_string(action)


def closest(word: str, candidates: Iterable[str], strip: str = "") -> str | None:
    """The candidate `word` most likely misspells, or None when none is close.

    difflib's close matches (compared without the leading `strip` characters, so that
    `--` alone does not make two options alike), the fewest edits first and, among
    those, one of `word`'s length (`--seedz`: `--seeds` before `--seed`).
    """
    by_name = {candidate.lstrip(strip): candidate for candidate in candidates}
    name = word.lstrip(strip)
    close = difflib.get_close_matches(name, list(by_name), n=5)
    if not close:
        return None
    best = min(close, key=lambda c: (_edits(name, c), abs(len(c) - len(name))))
    return by_name[best]


def _edits(a: str, b: str) -> int:
    """Levenshtein distance: insertions, deletions and substitutions from `a` to `b`."""
    row = list(range(len(b) + 1))
    for i, char_a in enumerate(a, 1):
        previous, row[0] = row[0], i
        for j, char_b in enumerate(b, 1):
            substitute = previous + (char_a != char_b)
            previous, row[j] = row[j], min(row[j] + 1, row[j - 1] + 1, substitute)
    return row[-1]


class Parser(argparse.ArgumentParser):
    """An `ArgumentParser` whose usage errors are one line on stderr and exit code 2.

    `error: unrecognized option --seedz (did you mean --seeds?)`; an invalid choice
    names the closest choice the same way. `--help` still shows the whole usage.
    """

    def parse_args(self, args=None, namespace=None):
        namespace, extras = self.parse_known_args(args, namespace)
        if extras:
            self.error(self._unrecognized(extras))
        return namespace

    def _unrecognized(self, extras: list[str]) -> str:
        """The message of the first unknown word of `extras` (an option, else a value)."""
        options = [word for word in extras if word.startswith("-") and word != "-"]
        if not options:
            return f"unrecognized argument {extras[0]!r} ({self._help_hint()})"
        word = options[0].split("=", 1)[0]
        known = [flag for action in self._actions for flag in action.option_strings]
        close = closest(word, known, strip="-")
        hint = f"did you mean {close}?" if close else self._help_hint()
        return f"unrecognized option {word} ({hint})"

    def _help_hint(self) -> str:
        return f"{self.prog} --help lists the options"

    def _check_value(self, action, value):
        if action.choices is not None and value not in action.choices:
            choices = [str(choice) for choice in action.choices]
            close = closest(str(value), choices)
            hint = f"did you mean {close}?" if close else "choose from " + ", ".join(choices)
            name = "/".join(action.option_strings) or action.dest
            raise argparse.ArgumentError(
                None, f"argument {name}: invalid choice: {value!r} ({hint})"
            )
        super()._check_value(action, value)

    def error(self, message: str):
        self.exit(2, f"error: {' '.join(str(message).split())}\n")


def given_options(parser: argparse.ArgumentParser, argv: list[str]) -> set[str]:
    """The `dest` names of the options written on `argv` (not filled in by a default)."""
    actions = parser._actions
    saved = [action.default for action in actions]
    try:
        for action in actions:
            action.default = argparse.SUPPRESS
        namespace, _ = parser.parse_known_args(argv)
    finally:
        for action, default in zip(actions, saved, strict=True):
            action.default = default
    return set(vars(namespace))


# Options whose flag is not their dest spelled with dashes.
FLAGS = {
    "capacity": "--replay-capacity",
    # The training safety layer's options (`DQNConfig.shield_*`), apart from the
    # evaluation layer's --shield / --shield-speed of experiments.fleet.
    "shield_act": "--train-shield",
    "shield_penalty": "--train-shield-penalty",
    "shield_weight": "--train-shield-weight",
    "shield_speed": "--train-shield-speed",
    "shield_envs": "--train-shield-envs",
}


def option_name(dest: str) -> str:
    return FLAGS.get(dest, "--" + dest.replace("_", "-"))


class Session:
    """One CLI command's signal handling and resume hint (see the module docstring)."""

    def __init__(self, prog: str):
        self.prog = prog
        self.out: Path | None = None  # set once the run directory is known and written
        self.stopper = None
        self.envs: dict[str, Any] = {}  # envs built by this command (experiments.pipeline)

    def check(self, moment: str) -> None:
        """Raise `TrainingInterrupted` if a stop signal arrived (before/after `moment`)."""
        from nddqn_jax import train

        if self.stopper is not None and self.stopper.signal_name is not None:
            where = f"stopped by {self.stopper.signal_name} {moment}"
            raise train.TrainingInterrupted(where, where)

    def hint(self) -> str:
        if self.out is None:
            return "nothing was written yet; run the same command again"
        return f"continue with: {self.prog} --resume --out {self.out}"


def _one_line_warning(message, category, filename, lineno, line=None) -> str:
    return f"warning: {message}\n"


def fail(message: str) -> int:
    print(f"error: {str(message).splitlines()[0] if str(message) else message}", file=sys.stderr)
    return 2


def training_exit(err: Exception, hint: str | None = None) -> int:
    """Print a stopped training's message; its exit code (130 interrupted, 3 non-finite)."""
    from nddqn_jax import train

    if isinstance(err, train.TrainingInterrupted):
        text = err.where if hint else str(err)
        print(f"interrupted: {text}" + (f"; {hint}" if hint else ""), file=sys.stderr)
        return 130
    print(f"error: {err}", file=sys.stderr)
    return 3


def run_cli(prog: str, body: Callable[[Session], int]) -> int:
    """Run `body(session)` under one stop-signal handler; map every stop to one line and a code."""
    from nddqn_jax import checkpoint, train

    session = Session(prog)
    previous_format = warnings.formatwarning
    warnings.formatwarning = _one_line_warning
    try:
        with train.StopSignals() as stopper:
            session.stopper = stopper
            try:
                code = body(session)
                session.check("at the end")  # a signal during the last output
                return code
            except KeyboardInterrupt:
                where = "stopped at once by a second signal"
                raise train.TrainingInterrupted(where, where) from None
    except KeyboardInterrupt:  # a signal right as the handler was being removed
        return training_exit(train.TrainingInterrupted("stopped", "stopped"), session.hint())
    except train.TrainingInterrupted as err:
        return training_exit(err, session.hint())
    except train.NonFiniteError as err:
        return training_exit(err)
    except (ValueError, FileNotFoundError, checkpoint.CheckpointError) as err:
        return fail(str(err))
    finally:
        warnings.formatwarning = previous_format
