#!/usr/bin/env bash
# Idempotent bootstrap of a fresh machine (Debian 12): Debian packages, then a .venv made
# from a Python >= 3.12 interpreter with the pinned stack of pyproject.toml.
# Re-running it does nothing when everything is in place.
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES=(yade python3-h5py)

need_apt=()
for pkg in "${APT_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || need_apt+=("$pkg")
done
if [ ${#need_apt[@]} -gt 0 ]; then
    echo "setup: installing Debian packages: ${need_apt[*]}"
    SUDO=""
    if [ "$(id -u)" -ne 0 ]; then
        command -v sudo >/dev/null || { echo "setup: need root (or sudo) to apt-get install ${need_apt[*]}" >&2; exit 1; }
        SUDO="sudo"
    fi
    $SUDO apt-get update -q
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends "${need_apt[@]}"
fi

find_python() {
    local candidates=()
    for name in python3.13 python3.12; do
        command -v "$name" >/dev/null 2>&1 && candidates+=("$(command -v "$name")")
    done
    local roots=()
    command -v pyenv >/dev/null 2>&1 && roots+=("$(pyenv root)")
    roots+=("${PYENV_ROOT:-$HOME/.pyenv}")
    for root in "${roots[@]}"; do
        for v in "$root"/versions/3.13* "$root"/versions/3.12*; do
            [ -x "$v/bin/python" ] && candidates+=("$v/bin/python")
        done
    done
    for c in "${candidates[@]}"; do
        if "$c" -c 'import sys, venv; sys.exit(0 if sys.version_info >= (3, 12) else 1)' 2>/dev/null; then
            echo "$c"; return 0
        fi
    done
    return 1
}

if [ ! -x .venv/bin/python ]; then
    PY=$(find_python) || {
        echo "setup: no Python >= 3.12 found (looked for python3.13, python3.12 and pyenv versions)." >&2
        echo "setup: install one, e.g. 'pyenv install 3.12' or 'apt-get install python3.12-venv', then re-run." >&2
        exit 1
    }
    echo "setup: creating .venv from $PY ($("$PY" --version))"
    "$PY" -m venv .venv
fi

stamp=.venv/.setup-stamp
want=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
    echo "setup: installing the pinned Python stack into .venv"
    .venv/bin/python -m pip install -q --upgrade pip
    .venv/bin/python -m pip install -q -e ".[test]"
    echo "$want" > "$stamp"
fi
# the startup hook of the environment (ddfenics_startup.py): `import ddfenics` first, whatever the order
.venv/bin/python -m ddfenics_startup
