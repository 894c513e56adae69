"""One-line command-line errors: the value, what is accepted, no traceback, no tyro internals.

Two kinds of bad input reach ``tandem``: flags tyro cannot parse or that a config's
``__post_init__`` refuses (tyro reports both in a box, naming its internal wrapper fields
``__tyro-dummy-inner__...``), and values a command refuses once it runs (a missing
checkpoint, a corrupt demo file). :func:`one_line_parse_errors` turns the first kind into a
:class:`UsageError` through tyro's parse-error hook; ``tandem.cli.main`` prints either kind as
one ``error: ...`` line. :func:`check_arg` is the check a command's argument dataclass runs in
``__post_init__``.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from tandem.config import ConfigError

INTERNAL_PREFIX = "__tyro-dummy-inner__."
_CONVERSION = re.compile(r"^(?:invalid literal for int\(\) with base 10|could not convert string to float): (.*)$")
_KINDS = {"INT": "an integer", "FLOAT": "a number", "STR": "a string", "PATH": "a path"}


class UsageError(Exception):
    """A command line tyro refused, as one line."""


def check_arg(ok: bool, flag: str, value: Any, accepted: str) -> None:
    """Refuse a command argument: ``--flag = value is invalid: accepted ...``."""
    if not ok:
        raise ConfigError(f"{flag} = {value!r} is invalid: accepted {accepted}")


def _name(arg) -> str:
    """How the user spells an argument: its flag, or a positional's field name in capitals
    (``NAME``, as the commands' own checks name positionals: ``SKILL``)."""
    names = [n.removeprefix(INTERNAL_PREFIX) for n in arg.lowered.name_or_flags]
    if names and not any(n.startswith("-") for n in names):
        return "/".join(n.upper() for n in names)
    return "/".join(names) if names else str(arg.lowered.metavar)


def _accepted(metavar: Any) -> str:
    metavar = str(metavar)
    if metavar.startswith("{") and metavar.endswith("}"):
        return ", ".join(metavar[1:-1].split(","))
    return _KINDS.get(metavar, metavar)


def one_line(event: Any, command: str) -> str | None:
    """The one-line message for a tyro parse-error event (None: an event this does not know,
    left to tyro). ``command``: ``tandem`` and the subcommand, for the help hint."""
    from tyro import _errors as E  # tyro's hook events (private module: see one_line_parse_errors)

    hint = f"see `{command} --help`"
    if isinstance(event, E.InstantiationFailure):
        if event.argument is None:  # a config's __post_init__: its message names field, value, range
            return event.message
        m = _CONVERSION.match(event.message)
        value = m.group(1) if m else None
        accepted = _accepted(event.argument.lowered.metavar)
        if value is not None:
            return f"{_name(event.argument)} = {value} is invalid: accepted {accepted}"
        return f"{_name(event.argument)}: {event.message} (accepted {accepted})"
    if isinstance(event, E.InvalidChoice):
        return f"{_name(event.argument)} = {event.value!r} is invalid: accepted {', '.join(event.choices)}"
    if isinstance(event, E.UnrecognizedArgs):
        return f"unrecognized arguments {' '.join(event.tokens)}: {hint}"
    if isinstance(event, E.MissingArgs):
        missing = ", ".join(f"{_name(a.arg)} ({_accepted(a.arg.lowered.metavar)})" for a in event.missing_arguments)
        return f"missing {missing}: {hint}"
    if isinstance(event, E.BadValue):
        if event.reason == "too_few_values":
            return f"{_name(event.argument)} needs a value: accepted {_accepted(event.argument.lowered.metavar)}"
        return f"{_name(event.argument)} takes no value, got {event.offending_value!r}: {hint}"
    if isinstance(event, E.MissingSubcommand):
        names = ", ".join(event.subcommand_spec.parser_from_name)
        return f"a command is required: accepted {names}"
    return None


@contextlib.contextmanager
def one_line_parse_errors(command: str) -> Iterator[None]:
    """Within the block, tyro's parse errors raise :class:`UsageError` (one line) instead of
    printing a box. Uses tyro's parse-error hook (``tyro._errors.on_parse_error``, private in
    tyro 1.0: pinned in pyproject.toml, and ``tests/test_cli_errors.py`` fails if it changes);
    without it tyro's own output stands."""
    try:
        from tyro._errors import on_parse_error
    except ImportError:
        yield
        return

    def hook(event) -> None:
        msg = one_line(event, command)
        if msg is not None:
            raise UsageError(msg)

    with on_parse_error(hook):
        yield


PPO_RUN_MARKERS = ("progress.csv", "resume/model.zip")
"""Files that show a directory holds a PPO training run (train-skill, train-baseline)."""
PPO_RUN_FILES = ("resume", "policy.safetensors", "obs_norm.json")
"""What else such a run writes there: removed with ``--overwrite``."""


def check_fresh_run(
    run_dir: str | Path, markers: tuple[str, ...], resume: bool, overwrite: bool, clear: tuple[str, ...] = ()
) -> None:
    """Refuse to start a training run from scratch in ``run_dir`` over one that is there (any of
    ``markers`` exists) unless ``resume`` (continue it) or ``overwrite`` (start it again: the old
    run's ``markers`` and ``clear`` files and folders are removed first, so that a later
    ``--resume`` cannot pick up the old run)."""
    import shutil

    run_dir = Path(run_dir)
    found = [m for m in markers if (run_dir / m).exists()]
    if found and not (resume or overwrite):
        raise ConfigError(
            f"{str(run_dir)!r} already holds a run ({', '.join(found)}): --resume to continue it, "
            "--overwrite to train it again from scratch, or another directory"
        )
    if overwrite and not resume:
        for name in (*markers, *clear):
            path = run_dir / name
            if path.is_dir():
                shutil.rmtree(path)
            else:
                path.unlink(missing_ok=True)
