"""The package's ``shearzone`` command: the program itself.

``pip install`` puts a ``shearzone`` script on the PATH that calls
:func:`main`, which hands the command line to the engine's own program
(``shearzone::program::main``, the code the ``shearzone`` binary runs), so
the command prints and writes exactly what the binary does. It takes over
SIGINT and SIGTERM as the binary does, so it is the console script's entry,
not a function to call from a notebook (use :func:`shearzone.run` there).
"""

import sys

from . import _core


def main() -> int:
    """Runs ``shearzone`` with ``sys.argv`` and returns its exit code."""
    return _core.main(sys.argv)


if __name__ == "__main__":
    sys.exit(main())
