#!/bin/sh
# Regenerates docker/constraints.txt: the exact versions of the [project] dependencies (and theirs)
# that the image installs. A clean venv, so that nothing of a developer's venv (test or view
# extras) is pinned. Run from the repository root with the image's Python minor (python:3.11-slim):
#   sh docker/freeze.sh [python3.11]
set -eu
python=${1:-python3.11}
venv=$(mktemp -d)/venv
"$python" -m venv "$venv"
"$venv/bin/pip" install --quiet --upgrade pip
"$venv/bin/pip" install --quiet .
{
    echo "# The image's pinned dependencies: pip freeze of a clean venv with the [project] dependencies"
    echo "# of pyproject.toml ($("$venv/bin/python" -c 'import platform; print("CPython", platform.python_version())')). Regenerate with: sh docker/freeze.sh"
    "$venv/bin/pip" freeze --exclude-editable | grep -v '^cgvf-swarm[ @=]'
} > docker/constraints.txt
rm -rf "$(dirname "$venv")"
echo "docker/constraints.txt: $(grep -vc '^#' docker/constraints.txt) pins"
