"""Run a command in a real X window: a private Xvfb server per call.

``xvfb-run -a`` picks its display number by looking for a free lock file, which races when
two test workers start at once: both pick the same number, one server fails to start, and
its client draws on the other's server until that one exits under it ("Could not create
shader object", the window destroyed). ``Xvfb -displayfd`` lets the server claim a free
display itself and report it, so parallel workers each get their own.

In the project's CI (on xvfb-run) and in one of eight full runs of the suite on fresh
clones here (on a server of its own), the reading-layout window's first render found no
current OpenGL context ("Could not create shader object"; PyVista then closes the
window); it never failed when the test ran alone, beside the other window tests, under
CPU load or with a cold numba cache.  A command that fails that way is run once more on a new server; a second
failure fails the test, with both runs' errors.
"""

import os
import shutil
import subprocess
import warnings

import pytest

XVFB = shutil.which("Xvfb")

needs_xvfb = pytest.mark.skipif(
    XVFB is None, reason="Xvfb missing: `make test` installs Debian's xvfb; run the suite through it")


NO_CONTEXT = "Could not create shader object"


def run_in_window(args, env=None, timeout=600, screen="640x480x24"):
    """Run ``args`` with DISPLAY set to a fresh Xvfb server; stop the server afterwards.

    Returns the command's ``subprocess.CompletedProcess`` (text output captured); a run
    whose window got no OpenGL context is repeated once (see the module's docstring).
    """
    proc = _run_on_new_server(args, env, timeout, screen)
    if proc.returncode != 0 and NO_CONTEXT in proc.stderr:
        first = proc.stderr
        test = os.environ.get("PYTEST_CURRENT_TEST", "a real-window command").split(" ")[0]
        warnings.warn(f"{NO_CONTEXT!r} on the first run of {test}: run again on a new Xvfb server",
                      stacklevel=2)  # in the suite's warnings summary: how often it happens
        proc = _run_on_new_server(args, env, timeout, screen)
        if proc.returncode != 0:
            proc.stderr = f"first run:\n{first[-3000:]}\nsecond run:\n{proc.stderr}"
    return proc


def _run_on_new_server(args, env, timeout, screen):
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
