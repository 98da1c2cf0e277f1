"""A PostgreSQL server of its own, for tests and benchmarks: Debian's ``postgresql`` binaries
(``make setup-dev`` installs them where it is root), a cluster made in a temporary directory,
listening on 127.0.0.1 and a free port only, removed when done.

As root the server runs as the ``postgres`` user the Debian package creates (PostgreSQL refuses
to run as root).
"""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import signal
import subprocess
import tempfile
import threading
from pathlib import Path

from .testing import free_port

SUPERUSER = "postgres"


def binaries() -> Path | None:
    """The folder of initdb / pg_ctl: Debian's newest /usr/lib/postgresql/<v>/bin, else PATH."""
    versions = sorted(glob.glob("/usr/lib/postgresql/*/bin/pg_ctl"), key=lambda p: int(Path(p).parent.parent.name))
    if versions:
        return Path(versions[-1]).parent
    found = shutil.which("pg_ctl")
    return Path(found).resolve().parent if found else None


class PostgresServer:
    """``start()`` makes the cluster (first time) and starts the server; ``stop()`` stops it and
    keeps its files, so a test can take the database away and bring it back; ``remove()`` ends
    it for good. ``url(db)`` is a libpq URL on loopback."""

    def __init__(self, durable: bool = False) -> None:
        bin_dir = binaries()
        if bin_dir is None:
            raise FileNotFoundError("PostgreSQL's server binaries (initdb, pg_ctl) are not installed: "
                                    "apt-get install postgresql (make setup-dev does, as root)")
        self._bin = bin_dir
        self.port = free_port()
        self._root = Path(tempfile.mkdtemp(prefix="swarmtrack-pg-"))
        self.data = self._root / "data"
        self._user = None
        if os.geteuid() == 0:
            self._user = pwd.getpwnam("postgres")
            os.chown(self._root, self._user.pw_uid, self._user.pw_gid)
        # Tests need no crash safety; a benchmark of the real thing asks for it (durable=True).
        self._options = [] if durable else ["-c", "fsync=off", "-c", "synchronous_commit=off",
                                            "-c", "full_page_writes=off"]
        self._made = False
        self._sigterm_set = False

    def _run(self, *command: str, timeout_s: float = 60.0) -> None:
        prefix = ["runuser", "-u", "postgres", "--"] if self._user is not None else []
        done = subprocess.run([*prefix, *command], capture_output=True, text=True, timeout=timeout_s)
        if done.returncode != 0:
            raise RuntimeError(f"{' '.join(command[:2])} failed ({done.returncode}): {done.stderr.strip()[-2000:]}")

    def start(self) -> "PostgresServer":
        if not self._made:
            self._run(str(self._bin / "initdb"), "-D", str(self.data), "-U", SUPERUSER, "--auth=trust",
                      "--encoding=UTF8", "--locale=C.UTF-8")
            self._made = True
        options = " ".join(["-c", "listen_addresses=127.0.0.1", "-p", str(self.port),
                            "-c", f"unix_socket_directories={self._root}", *self._options])
        self._run(str(self._bin / "pg_ctl"), "-D", str(self.data), "-o", options, "-l", str(self._root / "log"),
                  "-w", "-t", "60", "start")
        return self

    def stop(self) -> None:
        """Stop the server (fast shutdown: open connections are cut, as when a server goes down)."""
        self._run(str(self._bin / "pg_ctl"), "-D", str(self.data), "-m", "fast", "-w", "stop")

    def remove(self) -> None:
        try:
            if (self.data / "postmaster.pid").exists():
                self.stop()
        finally:
            shutil.rmtree(self._root, ignore_errors=True)

    def url(self, dbname: str = "postgres") -> str:
        return f"postgresql://{SUPERUSER}@127.0.0.1:{self.port}/{dbname}"

    def create_database(self, name: str) -> str:
        """A new empty database; returns its URL."""
        import psycopg  # the API's driver: only servers' users need it

        with psycopg.connect(self.url(), autocommit=True) as conn:
            conn.execute(f'CREATE DATABASE "{name}"')
        return self.url(name)

    def __enter__(self) -> "PostgresServer":
        # The server outlives its starter (pg_ctl detaches it), and a process ended by SIGTERM
        # runs no ``finally``: while this block runs, a SIGTERM that would end the process
        # outright raises SystemExit instead, so that __exit__ stops the server.
        if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
            self._sigterm_set = True
            signal.signal(signal.SIGTERM, _exit_on_sigterm)
        return self.start()

    def __exit__(self, *exc) -> None:
        try:
            self.remove()
        finally:
            if self._sigterm_set:
                signal.signal(signal.SIGTERM, signal.SIG_DFL)
                self._sigterm_set = False


def _exit_on_sigterm(signum, _frame) -> None:
    raise SystemExit(128 + signum)
