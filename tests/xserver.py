"""Run a command in a real X window: a private Xvfb server per call.

``xvfb-run -a`` picks its display number by looking for a free lock file, which races when
two test workers start at once: both pick the same number, one server fails to start, and
its client draws on the other's server until that one exits under it ("Could not create
shader object", the window destroyed). ``Xvfb -displayfd`` lets the server claim a free
display itself and report it, so parallel workers each get their own.
"""

import os
import shutil
import subprocess

import pytest

XVFB = shutil.which("Xvfb")

needs_xvfb = pytest.mark.skipif(
    XVFB is None, reason="Xvfb missing: `make test` installs Debian's xvfb; run the suite through it")


def run_in_window(args, env=None, timeout=600, screen="640x480x24"):
    """Run ``args`` with DISPLAY set to a fresh Xvfb server; stop the server afterwards.

    Returns the command's ``subprocess.CompletedProcess`` (text output captured).
    """
    read, write = os.pipe()
    server = subprocess.Popen([XVFB, "-displayfd", str(write), "-screen", "0", screen, "-nolisten", "tcp"],
                              pass_fds=(write,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write)
    try:
        with os.fdopen(read) as pipe:
            number = pipe.readline().strip()
        if not number:
            raise RuntimeError(f"Xvfb exited with status {server.wait(timeout=10)} before reporting a display")
        full = dict(os.environ, **(env or {}))
        full["DISPLAY"] = f":{number}"
        return subprocess.run(args, capture_output=True, text=True, env=full, timeout=timeout)
    finally:
        server.terminate()
        try:
            server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()
