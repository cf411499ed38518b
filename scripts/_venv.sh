# Sourced by scripts/demo and scripts/test: make (once) and use the project's virtual
# environment, so both work with Debian's own python3 (PEP 668 refuses `pip install` outside
# a virtual environment there). Sets PY to the environment's python.
VENV="${CLUSTERSPACE_VENV:-.venv}"
if ! python3 -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
  echo "error: python3: expected Python 3.11 or newer, got $(python3 --version 2>&1)" >&2
  exit 2
fi
if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -m pip --version >/dev/null 2>&1; then
  rm -rf "$VENV"
  if ! python3 -m venv "$VENV" >/dev/null 2>&1; then
    # Debian and Ubuntu ship venv's pip bootstrap as a separate package.
    rm -rf "$VENV"
    SUDO=""
    [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    PYV="$(python3 -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')"
    export DEBIAN_FRONTEND=noninteractive
    $SUDO apt-get install -y --no-install-recommends "python$PYV-venv" >/dev/null 2>&1 \
      || { $SUDO apt-get update >/dev/null && \
           $SUDO apt-get install -y --no-install-recommends "python$PYV-venv"; }
    python3 -m venv "$VENV"
  fi
fi
PY="$VENV/bin/python"
export PATH="$(cd "$VENV/bin" && pwd):$PATH"  # `clusterspace` and tools run from the environment
