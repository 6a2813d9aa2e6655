"""The ``bp`` program (and ``python -m beerpong_core``): Ctrl-C is answered from its first line on.

Python's own handler turns Ctrl-C into a ``KeyboardInterrupt`` wherever the
interpreter is, and while the command line's modules are still being imported
(click, numpy, pydrake: a second or more on a loaded machine) that is a
traceback and a death by SIGINT instead of the shell's 130.  Nothing is open
while ``bp`` starts, so until :func:`beerpong_core.cli.main` puts its own
handler in place, Ctrl-C prints "(interrupted)" and exits 130 at once.  Only
the interpreter's own start, before this module runs (about 20 ms), is
outside it.
"""

import os
import signal


def _interrupted_while_starting(signum, frame):
    os.write(2, b"(interrupted)\n")
    os._exit(128 + signum)


_interrupted_while_starting.beerpong_starting = True  # type: ignore[attr-defined]  # (this module may run twice:
# as __main__ and as beerpong_core.__main__, so the CLI recognises the handler by this mark, not by identity)


def answer_ctrl_c_while_starting() -> None:
    """Exit 130 with "(interrupted)" on Ctrl-C until the CLI installs its own handler (when Python's is in place)."""
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _interrupted_while_starting)


def replaceable_sigint_handler() -> bool:
    """Whether SIGINT's handler is Python's own or the start-up one: the CLI replaces those, and no other
    (a program that embeds the CLI keeps its own)."""
    handler = signal.getsignal(signal.SIGINT)
    return handler is signal.default_int_handler or getattr(handler, "beerpong_starting", False)


def main() -> None:
    answer_ctrl_c_while_starting()
    from .cli import main as cli_main

    cli_main()


if __name__ == "__main__":
    main()
