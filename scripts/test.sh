#!/usr/bin/env bash
# Installs whatever the tests need that is missing (idempotently), then runs the test suite:
# the fast unit tests, the small real-solver tests (marker `solver`) and the end-to-end runs (`slow`).
# Extra arguments go to pytest.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# the sweep tests start a real single-node Slurm cluster (scripts/slurm_cluster.sh); the report test renders the
# HTML report in headless Chromium (tests/test_report_browser.py; it skips without it). install.sh installs only
# the packages that are missing, so a second run only checks.
PWF_EXTRAS="solvers,test" PWF_APT_EXTRA="slurmctld slurmd slurm-client munge chromium ${PWF_APT_EXTRA:-}" \
  bash "$here/scripts/install.sh"
venv="${PWF_VENV:-$here/.venv}"
cd "$here"
# pystencils caches its compiled kernels by a hash that depends on the hash seed: fix it so they are reused
export PYTHONHASHSEED=0
"$venv/bin/ruff" check proppant_wf tests bench
exec "$venv/bin/python" -m pytest -q "$@"
