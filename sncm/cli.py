"""What every console script's parser shares: the help formatter that shows defaults, and the flag
table (one name per concept across ``sncm-*`` and ``sncm``; tests/test_flags.py holds every parser
to it).

A default is shown by argparse (``(default: X)``), never typed into the help by hand, so a changed
default cannot leave a stale help line. It is left out where it says nothing: ``None`` (the help
then says in words what happens), ``False`` of a switch, an empty value.
"""

from __future__ import annotations

import argparse

# concept -> (the flag every tool uses, names that mean the same and are refused)
FLAGS: dict[str, tuple[str, tuple[str, ...]]] = {
    "progress": ("--no-progress", ("--quiet", "--silent", "--progress", "--no-progress-bar")),
    # worker processes that drive episodes or read data (sncm study's --jobs is another concept:
    # whole training runs at once, as make -j)
    "workers": ("--workers", ("--eval-workers", "--num-workers", "--procs", "--processes", "--nproc")),
    # compute threads of the tool's one process: torch's (training, export) or onnxruntime's
    # intra-op threads (serving); serving's --inter-op-threads and --decode-threads are other pools
    "threads": ("--threads", ("--intra-op-threads", "--num-threads", "--torch-threads", "--n-threads")),
    # the int8 graphs: a value everywhere (true / false, and auto where a bundle decides); bare = true
    "int8": ("--int8", ("--quantize", "--int8-mode")),
    # the folder a command writes into
    "output folder": ("--out", ("--dest", "--output", "--out-dir", "--output-dir", "--outdir")),
}

_NO_DEFAULT_SHOWN = (
    argparse._HelpAction,
    argparse._VersionAction,
    argparse._StoreTrueAction,
    argparse._StoreFalseAction,
    argparse._StoreConstAction,
    argparse._AppendConstAction,
    argparse._SubParsersAction,
    argparse.BooleanOptionalAction,  # it adds its own
)


def shows_default(action: argparse.Action) -> bool:
    """Whether the formatter appends ``(default: X)`` to this action's help."""
    if isinstance(action, _NO_DEFAULT_SHOWN) or action.help == argparse.SUPPRESS:
        return False
    if action.default in (None, argparse.SUPPRESS, "", (), []):
        return False
    return bool(action.option_strings) or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE)


class _Defaults:
    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "%(default)" in text or not shows_default(action):
            return text
        return f"{text} (default: %(default)s)" if text else "(default: %(default)s)"


class HelpFormatter(_Defaults, argparse.HelpFormatter):
    """Wrapped description; defaults shown."""


class RawHelpFormatter(_Defaults, argparse.RawDescriptionHelpFormatter):
    """Description and epilog kept as written (a module docstring with examples); defaults shown."""


class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` with :class:`HelpFormatter` unless told otherwise; its
    sub-parsers are of this class too (argparse makes them of the parent's class)."""

    def __init__(self, *args, formatter_class=HelpFormatter, **kwargs) -> None:
        super().__init__(*args, formatter_class=formatter_class, **kwargs)
