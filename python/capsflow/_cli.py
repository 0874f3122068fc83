"""The ``capsflow`` command that ``pip install`` puts on the PATH: the Rust command line
(``capsflow run``, ``resume``, ``fit``, ``bench``, ``sweep``, ``plot``, ``render``), run in
this process through the extension module, with the same arguments, messages and exit
statuses as the binary built with ``cargo``."""

from __future__ import annotations

import os
import shutil
import sys
from typing import List, Optional

from . import _native
from .errors import CapsflowError


def command_path() -> str:
    """The ``capsflow`` console command of this installation (what ``sweep`` starts its points
    with): beside the interpreter, else the one on the PATH."""
    here = os.path.join(os.path.dirname(sys.executable), "capsflow")
    if os.path.exists(here):
        return here
    found = shutil.which("capsflow")
    if found is None:
        raise CapsflowError(
            "the capsflow command is not installed beside this Python (pip install ./python)"
        )
    return found


def main(argv: Optional[List[str]] = None) -> None:
    """Runs ``capsflow ARGS...`` (``argv`` default: ``sys.argv``); exits with the binary's
    status (1 after an error, printed as ``error: ...``)."""
    args = list(sys.argv if argv is None else argv)
    if not args:
        args = ["capsflow"]
    args[0] = "capsflow"
    exe = os.path.abspath(sys.argv[0]) if argv is None else command_path()
    if not os.path.exists(exe):
        exe = command_path()
    try:
        _native.cli_main(args, exe)
    except CapsflowError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        sys.exit(130)


if __name__ == "__main__":
    main()
