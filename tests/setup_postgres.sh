#!/usr/bin/env bash
# Installs Debian's PostgreSQL server for tests/test_postgres.py, whose fixture (tests/conftest.py)
# starts a throw-away server of its own on 127.0.0.1. Idempotent: returns at once when initdb is
# on PATH or under /usr/lib/postgresql/*/bin (where Debian's package puts it).
#
# Only the binaries are needed: the package's own cluster (postgresql-common creates one and,
# where a service manager runs, starts it) is not used by the tests.
#
# As root (CI) an install failure fails this script, so the test run stops loudly; without root
# it only warns, and the test then fails saying PostgreSQL was not found (the issue requires it
# to run, so it does not skip).
set -euo pipefail

PACKAGES=(postgresql)

found() {
    command -v initdb >/dev/null 2>&1 || compgen -G "/usr/lib/postgresql/*/bin/initdb" >/dev/null
}

if found; then
    exit 0
fi

if [ "$(id -u)" -eq 0 ]; then
    SUDO=()
elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
    SUDO=(sudo -n)
else
    echo "setup_postgres.sh: PostgreSQL (initdb) is missing and this user cannot install packages;" \
        "run 'apt-get install postgresql' as root. tests/test_postgres.py will fail." >&2
    exit 0
fi

if ! command -v apt-get >/dev/null 2>&1; then
    echo "setup_postgres.sh: PostgreSQL (initdb) is missing and apt-get is not available;" \
        "tests/test_postgres.py will fail." >&2
    exit 0
fi

echo "setup_postgres.sh: installing ${PACKAGES[*]} ..." >&2
export DEBIAN_FRONTEND=noninteractive
"${SUDO[@]}" apt-get update -qq
"${SUDO[@]}" apt-get install -y -qq --no-install-recommends "${PACKAGES[@]}" >/dev/null

if ! found; then
    echo "setup_postgres.sh: apt-get finished but initdb is still missing" >&2
    exit 1
fi
initdb=$(command -v initdb || compgen -G "/usr/lib/postgresql/*/bin/initdb" | sort -V | tail -n 1)
echo "setup_postgres.sh: $("$initdb" --version)" >&2
