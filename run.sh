#!/usr/bin/env bash
# One entry point for a new user and for CI: creates the virtual environment on first use,
# installs (again only when requirements or packaging change), then runs a job.
#   ./run.sh demo [ARGS]   the main job: `workpiece-grasp demo ARGS`
#   ./run.sh test [ARGS]   the whole test suite (pytest ARGS)
#   ./run.sh CMD [ARGS]    any `workpiece-grasp` sub-command, e.g. `./run.sh sim-dataset --out d`
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="${WORKPIECE_GRASP_VENV:-$here/.venv}"
python="${PYTHON:-python3.11}"
command -v "$python" >/dev/null 2>&1 || python=python3

if [ ! -x "$venv/bin/python" ]; then
    echo "[run.sh] creating the virtual environment in $venv" >&2
    "$python" -m venv "$venv"
fi
stamp="$venv/.workpiece_grasp_installed"
want="$(cat "$here/requirements.txt" "$here/requirements-test.txt" "$here/setup.py" \
        "$here/setup.cfg" "$here/package.xml" | sha256sum | cut -d' ' -f1)"
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    echo "[run.sh] installing dependencies (first run takes about a minute)" >&2
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
        -r "$here/requirements.txt" -r "$here/requirements-test.txt"
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps \
        --no-build-isolation -e "$here"
    echo "$want" > "$stamp"
fi

# Local-only DDS discovery for everything started from here (DESIGN.md); a domain id of our own.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( 10 + $$ % 80 ))}"

job="${1:-demo}"
[ $# -gt 0 ] && shift
cd "$here"
case "$job" in
    test) exec "$venv/bin/python" -m pytest "$@" ;;
    *) exec "$venv/bin/workpiece-grasp" "$job" "$@" ;;
esac
