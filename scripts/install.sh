#!/usr/bin/env bash
# Installs everything proppant_wf needs on a fresh Debian 12 machine (run as root, or with sudo):
# the solver packages from Debian, a Python >= 3.12, the project's virtual environment (.venv) and the
# package with its solver extras. Idempotent: a second run only checks.
#
#   PWF_PYTHON=/path/to/python3.12   use this interpreter for the virtual environment
#   PWF_VENV=/path/to/venv           put the virtual environment there (default: ./.venv)
#   PWF_EXTRAS=solvers,test          extras to install (default: solvers)
#   PWF_APT_EXTRA="pkg ..."          more Debian packages (the tests add a single-node Slurm)
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${PWF_VENV:-$here/.venv}"
extras="${PWF_EXTRAS:-solvers}"

say() { printf '[install] %s\n' "$*" >&2; }

# --- system packages --------------------------------------------------------------------------
# libegl1 + libgl1-mesa-dri: OpenGL without a display (EGL, Mesa's software rasterizer) for the VTK wheel's
# off-screen 3-D pictures of a run (results/render.py)
apt_packages=(liggghts openmpi-bin openfoam gcc g++ make libegl1 libegl-mesa0 libgl1-mesa-dri ${PWF_APT_EXTRA:-})
missing=()
for p in "${apt_packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" -ne 0 ]; then
    say "missing Debian packages: ${missing[*]}; run this script as root (sudo) to install them"; exit 1
  fi
  say "apt-get install ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# --- a Python >= 3.12 ---------------------------------------------------------------------------
python_ok() { "$1" -c 'import sys, venv; sys.exit(0 if sys.version_info >= (3, 12) else 1)' >/dev/null 2>&1; }
find_python() {
  local c
  if [ -n "${PWF_PYTHON:-}" ]; then
    python_ok "$PWF_PYTHON" && { echo "$PWF_PYTHON"; return 0; }
    say "PWF_PYTHON=$PWF_PYTHON is not a working Python >= 3.12"; return 1
  fi
  for c in python3.13 python3.12 python3; do
    c="$(command -v "$c" 2>/dev/null)" || continue
    python_ok "$c" && { echo "$c"; return 0; }
  done
  # pyenv shims fail for versions that are not global: go to the interpreters themselves.
  if command -v pyenv >/dev/null 2>&1; then
    local root v
    root="$(pyenv root)"
    for v in $(pyenv versions --bare 2>/dev/null | sort -t. -k1,1n -k2,2n -r); do
      for c in "$root/versions/$v/bin/python3"; do
        [ -x "$c" ] && python_ok "$c" && { echo "$c"; return 0; }
      done
    done
  fi
  return 1
}
if [ -x "$venv/bin/python" ] && python_ok "$venv/bin/python"; then
  py="$venv/bin/python"
else
  if ! base="$(find_python)"; then
    say "no Python >= 3.12 found (checked PWF_PYTHON, python3.13/3.12/3 on PATH, pyenv)."
    say "Install one (e.g. 'pyenv install 3.12' or Debian 13's python3) and rerun, or set PWF_PYTHON=/path/to/python3.12."
    exit 1
  fi
  say "creating $venv with $base"
  "$base" -m venv "$venv"
  py="$venv/bin/python"
fi

# --- the package ----------------------------------------------------------------------------------
stamp="$venv/.pwf-installed"
want="$(cat "$here/pyproject.toml" | sha256sum | cut -c1-16) $extras"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  say "pip install -e .[$extras]"
  "$py" -m pip install -q --upgrade pip >/dev/null
  "$py" -m pip install -q -e "$here[$extras]"
  echo "$want" > "$stamp"
fi
say "ready: $venv/bin/pwf ($("$py" --version))"
