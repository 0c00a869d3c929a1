import glob
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from btmg_oc.robot import load_robot


@pytest.fixture(scope="session")
def robot():
    return load_robot("iiwa14", tool="peg45")


def postgres_bin() -> Path | None:
    """The folder of PostgreSQL's initdb and pg_ctl: from PATH, else the newest
    /usr/lib/postgresql/<major>/bin (Debian's package puts only wrappers on PATH)."""
    found = shutil.which("initdb")
    if found:
        return Path(found).resolve().parent  # a link on PATH: pg_ctl sits next to its target
    candidates = sorted(
        (Path(p).parent for p in glob.glob("/usr/lib/postgresql/*/bin/initdb")),
        key=lambda d: int(d.parent.name) if d.parent.name.isdigit() else -1,
    )
    return candidates[-1] if candidates else None


class PostgresServer:
    """A throw-away PostgreSQL server on 127.0.0.1 (trust authentication, user `postgres`),
    which a test may stop and start again on the same port and data."""

    def __init__(self, bin_dir: Path, port: int, data: Path, log: Path, opts: str, run) -> None:
        self.bin_dir, self.port, self.data, self.log, self.opts, self._run = bin_dir, port, data, log, opts, run
        self._made = 0

    def database(self, name: str | None = None) -> str:
        """Create a new database; its URL."""
        self._made += 1
        name = name or f"db{self._made}"
        out = subprocess.run(
            [self.bin_dir / "createdb", "-h", "127.0.0.1", "-p", str(self.port), "-U", "postgres", name],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert out.returncode == 0, f"createdb {name}: {out.stderr}"
        return f"postgresql://postgres@127.0.0.1:{self.port}/{name}"

    def start(self) -> subprocess.CompletedProcess:
        # -l: the server's output goes to a file, not to this pipe (pg_ctl -w would wait on it).
        pg_ctl = [self.bin_dir / "pg_ctl", "-D", self.data, "-l", self.log, "-o", self.opts]
        return self._run(*pg_ctl, "-w", "-t", "60", "start")

    def stop(self) -> subprocess.CompletedProcess:
        """Stop at once, as a crash would: every connection is cut."""
        return self._run(self.bin_dir / "pg_ctl", "-D", self.data, "-m", "immediate", "-w", "stop")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _postgres_server() -> Iterator[PostgresServer]:
    """Start a PostgreSQL server in a fresh folder and stop it afterwards; nothing is assumed
    to be running. It fails (not skips) without PostgreSQL: CI installs it
    (tests/setup_postgres.sh) and must run these tests. As root it runs as `nobody`, because
    initdb and postgres refuse to run as root."""
    bin_dir = postgres_bin()
    if bin_dir is None:
        pytest.fail(
            "PostgreSQL not found (initdb neither on PATH nor under /usr/lib/postgresql/*/bin); "
            "install it with `bash tests/setup_postgres.sh` (as root) or `apt-get install postgresql`"
        )
    as_user: dict = {}
    if os.geteuid() == 0:
        try:
            nobody = pwd.getpwnam("nobody")
        except KeyError:
            pytest.fail("running as root, and there is no user `nobody` to run PostgreSQL as")
        as_user = {"user": nobody.pw_uid, "group": nobody.pw_gid, "extra_groups": []}
    # Not under pytest's tmp folder: that one is private to this user, and `nobody` must reach it.
    # A short path besides: the server's Unix socket goes there too (paths of 107 bytes at most).
    root = Path(tempfile.mkdtemp(prefix="btmg-pg-", dir="/tmp" if as_user else None))
    if as_user:
        os.chown(root, as_user["user"], as_user["group"])
    data, log = root / "data", root / "server.log"
    env = {**os.environ, "LC_ALL": "C"}

    def pg(*args: str | Path, timeout: float = 120) -> subprocess.CompletedProcess:
        return subprocess.run([*args], capture_output=True, text=True, timeout=timeout, env=env, **as_user)

    try:
        # --no-sync and fsync=off (-F): a throw-away server need not survive a power cut.
        out = pg(bin_dir / "initdb", "-D", data, "--auth=trust", "-U", "postgres", "-E", "UTF8", "--locale=C", "-N")
        if out.returncode != 0:
            pytest.fail(f"initdb failed: {out.stderr or out.stdout}")
        for _ in range(3):  # the free port may be taken between the probe and the start
            port = _free_port()
            server = PostgresServer(bin_dir, port, data, log, f"-k {root} -h 127.0.0.1 -p {port} -F", pg)
            out = server.start()
            if out.returncode == 0:
                break
        else:
            pytest.fail(f"pg_ctl start failed: {out.stderr or out.stdout}\n{log.read_text() if log.exists() else ''}")
        try:
            yield server
        finally:
            server.stop()
    finally:
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope="session")
def postgres() -> Iterator[PostgresServer]:
    """A PostgreSQL server for the session (`_postgres_server`)."""
    yield from _postgres_server()


@pytest.fixture
def postgres_own() -> Iterator[PostgresServer]:
    """A PostgreSQL server of the test's own, which it may stop and start."""
    yield from _postgres_server()
