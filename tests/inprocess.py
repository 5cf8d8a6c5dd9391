"""A command's ``main()`` run in the test's process, as its console script calls it.

A new interpreter per command starts torch and SB3 anew (3.5 s each); here each xdist worker
imports them once. What the console script adds around ``main()`` (the interpreter, Ctrl-C and
signals, exit codes) is tested with real processes in tests/test_cli.py and tests/test_packaging.py.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import warnings
from dataclasses import dataclass


@dataclass
class Result:
    """What ``subprocess.run(..., capture_output=True, text=True)`` would give."""

    returncode: int
    stdout: str
    stderr: str


def run_main(module: str, *args: str, cwd=None, errors: tuple[type[Warning], ...] = ()) -> Result:
    """``uam_scripts.<module>.main(args)`` with its output captured and its exit status (0, or the
    ``SystemExit`` code). Any other exception propagates and fails the test, as a traceback would.
    ``errors``: warning categories raised as errors (``python -W error::RuntimeWarning``)."""
    main = importlib.import_module(f"uam_scripts.{module}").main
    out, err = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.ExitStack() as stack:
        if cwd is not None:
            stack.enter_context(contextlib.chdir(cwd))
        stack.enter_context(contextlib.redirect_stdout(out))
        stack.enter_context(contextlib.redirect_stderr(err))
        if errors:
            stack.enter_context(warnings.catch_warnings())
            for category in errors:
                warnings.simplefilter("error", category)
        try:
            main([str(a) for a in args])
        except SystemExit as e:
            code = 0 if e.code is None else e.code if isinstance(e.code, int) else 1
            if not isinstance(e.code, (int, type(None))):
                print(e.code, file=err)
    return Result(code, out.getvalue(), err.getvalue())
