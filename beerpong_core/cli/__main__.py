"""``python -m beerpong_core.cli``: as the ``bp`` script (Ctrl-C answered from the first line on)."""

from beerpong_core.__main__ import main

if __name__ == "__main__":
    main()
