"""A real Orthanc for the PACS tests: Debian's ``orthanc`` with the ``orthanc-dicomweb`` plugin.

:class:`Orthanc` starts ``Orthanc CONFIG`` on free loopback ports (HTTP and DICOM) with
a temporary storage folder and a generated configuration (DicomWeb plugin enabled, no
authentication, ``RemoteAccessAllowed`` false), waits until its REST API answers, and
stops it (SIGTERM, then SIGKILL) on :meth:`Orthanc.stop`.  ``make setup`` installs both
packages; where they are missing the fixture skips with the reason.
"""

from __future__ import annotations

import glob
import json
import shutil
import socket
import subprocess
import time
import urllib.error
import urllib.request
from pathlib import Path

PLUGIN_CANDIDATES = (
    "/usr/share/orthanc/plugins/libOrthancDicomWeb.so",  # Debian's orthanc-dicomweb (a link to the next)
    "/usr/lib/orthanc/libOrthancDicomWeb.so*",
)


def orthanc_binary() -> str | None:
    """The ``Orthanc`` executable, or None."""
    return shutil.which("Orthanc") or (str(Path("/usr/sbin/Orthanc")) if Path("/usr/sbin/Orthanc").exists() else None)


def dicomweb_plugin() -> str | None:
    """The DicomWeb plugin's shared library (where ``dpkg -L orthanc-dicomweb`` puts it), or None."""
    for pattern in PLUGIN_CANDIDATES:
        for path in sorted(glob.glob(pattern)):
            if Path(path).is_file():
                return path
    try:
        out = subprocess.run(["dpkg", "-L", "orthanc-dicomweb"], capture_output=True, text=True, timeout=20).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    libs = [line for line in out.splitlines() if "libOrthancDicomWeb.so" in line and Path(line).is_file()]
    return libs[0] if libs else None


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _EarlyExit(Exception):
    """Orthanc exited before it answered."""


class Orthanc:
    """One Orthanc server in ``workdir`` (storage, configuration and log)."""

    def __init__(self, workdir, start_timeout: float = 60.0):
        self.binary = orthanc_binary()
        self.plugin = dicomweb_plugin()
        if self.binary is None or self.plugin is None:
            raise FileNotFoundError("Orthanc or its DicomWeb plugin is not installed "
                                    "(Debian packages orthanc orthanc-dicomweb; make setup installs them)")
        self.workdir = Path(workdir)
        self.storage = self.workdir / "storage"
        self.storage.mkdir(parents=True, exist_ok=True)
        self.config = self.workdir / "orthanc.json"
        self.log = self.workdir / "orthanc.log"
        self.start_timeout = start_timeout
        self.process = None
        self._configure()

    def _configure(self):
        """New free ports and the configuration file that names them."""
        self.http_port = free_port()
        self.dicom_port = free_port()
        while self.dicom_port == self.http_port:
            self.dicom_port = free_port()
        self.config.write_text(json.dumps({
            "Name": "volrend-test",
            "StorageDirectory": str(self.storage),
            "IndexDirectory": str(self.storage),
            "HttpPort": self.http_port,
            "DicomPort": self.dicom_port,
            "DicomAet": "VOLRENDTEST",
            "RemoteAccessAllowed": False,
            "AuthenticationEnabled": False,
            "Plugins": [self.plugin],
            "DicomWeb": {"Enable": True, "Root": "/dicom-web/"},
        }, indent=2))

    @property
    def url(self) -> str:
        """The REST API root, ``http://127.0.0.1:PORT``."""
        return f"http://127.0.0.1:{self.http_port}"

    @property
    def dicomweb(self) -> str:
        """The DICOMweb base URL."""
        return f"{self.url}/dicom-web"

    def start(self, attempts: int = 3) -> "Orthanc":
        """Start the server and wait until ``/system`` and the DICOMweb root answer.

        A server that exits at once (another process took a port between the choice
        and the start) is tried again on new ports, ``attempts`` times in all.
        """
        for attempt in range(attempts):
            try:
                return self._start_once()
            except _EarlyExit:
                if attempt == attempts - 1:
                    raise RuntimeError(f"Orthanc exited at start {attempts} times:\n{self.log_tail()}") from None
                self._configure()
        raise AssertionError("unreachable")

    def _start_once(self) -> "Orthanc":
        logfile = open(self.log, "wb")
        try:
            self.process = subprocess.Popen([self.binary, str(self.config)], stdout=logfile,
                                            stderr=subprocess.STDOUT, cwd=self.workdir)
        finally:
            logfile.close()
        deadline = time.monotonic() + self.start_timeout
        while True:
            if self.process.poll() is not None:
                raise _EarlyExit()
            try:
                with urllib.request.urlopen(f"{self.url}/system", timeout=2) as r:
                    system = json.loads(r.read())
                with urllib.request.urlopen(f"{self.dicomweb}/studies", timeout=2) as r:
                    r.read()
                if system.get("HttpPort") == self.http_port:
                    return self
            except (urllib.error.URLError, ConnectionError, OSError, ValueError):
                pass
            if time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"Orthanc did not answer within {self.start_timeout:g} s:\n{self.log_tail()}")
            time.sleep(0.2)

    def stop(self):
        """Stop the server (SIGTERM, then SIGKILL after 20 s)."""
        if self.process is None or self.process.poll() is not None:
            return
        self.process.terminate()
        try:
            self.process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout=10)

    def log_tail(self, lines: int = 20) -> str:
        """The last lines of the server's log."""
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return "(no log)"

    def upload(self, path) -> dict:
        """Store one DICOM file through Orthanc's own REST API (``POST /instances``), not DICOMweb."""
        req = urllib.request.Request(f"{self.url}/instances", data=Path(path).read_bytes(), method="POST",
                                     headers={"Content-Type": "application/dicom"})
        with urllib.request.urlopen(req, timeout=30) as r:
            return json.loads(r.read())

    def get_json(self, path: str):
        """``GET`` a REST path (``/series``) as JSON."""
        with urllib.request.urlopen(f"{self.url}{path}", timeout=30) as r:
            return json.loads(r.read())

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
