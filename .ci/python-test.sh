#!/usr/bin/env bash
# CI: the Python package (python/) built from this checkout into a fresh
# virtual environment filled from the package index, then its tests:
# the committed studies reproduced through `evaluate`, the bad-input
# fixtures, OpenTURNS' FORM and subset simulation and SALib's Sobol study
# through the package. The GPU test runs on llvmpipe as the Rust suite's do
# (with CI set it fails rather than skips without an adapter).
set -euo pipefail
cd "$(dirname "$0")/.."
export CI="${CI:-true}"

python="${PYTHON:-python3}"
venv="$(mktemp -d)/venv"
trap 'rm -rf "$(dirname "$venv")"' EXIT

"$python" -m venv "$venv"
"$venv/bin/python" -m pip install --quiet --upgrade pip
"$venv/bin/python" -m pip install --quiet maturin numpy pandas pytest openturns SALib matplotlib
# The crate builds into python/target (its own target folder, kept between
# runs of a checkout).
"$venv/bin/python" -m pip install --quiet ./python
"$venv/bin/python" -m pip list 2>/dev/null | grep -Ei '^(eha-sweep|maturin|numpy|pandas|pytest|openturns|salib|matplotlib) '
# The bad-input test compares each error line with the binary's where it is
# built (the Slurm step builds target/release/eha-sweep before this one).
"$venv/bin/python" -m pytest python/tests -q
