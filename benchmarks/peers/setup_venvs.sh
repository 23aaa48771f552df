#!/usr/bin/env bash
# Create the peer virtual environments of benchmarks/peers (outside the repository).
#
#   bash benchmarks/peers/setup_venvs.sh            # every peer venv
#   bash benchmarks/peers/setup_venvs.sh placo      # only PlaCo's
#
# PlaCo pins its own Pinocchio (pin==3.8.0 for placo 0.10.2), which cannot live next to this
# project's pin, so PlaCo gets its own venv. The Pinocchio floor and this project's step run in
# the project's own environment (the interpreter that runs coordinator.py). The venvs live under
# $EELUME_TPIC_PEERS (default ~/.cache/eelume_tpic/peers/<peer>); coordinator.py looks there.
set -euo pipefail

ROOT="${EELUME_TPIC_PEERS:-$HOME/.cache/eelume_tpic/peers}"
PYTHON="${PYTHON:-python3}"
PLACO_VERSION="${PLACO_VERSION:-0.10.2}"  # the version of the measured runs (pins pin==3.8.0)
PEERS=("$@")
[ ${#PEERS[@]} -eq 0 ] && PEERS=(placo)

for peer in "${PEERS[@]}"; do
    case "$peer" in
        placo)
            venv="$ROOT/placo"
            echo "== placo: venv $venv (python: $($PYTHON --version 2>&1))"
            # a wheel for this Python must exist (no source build of PlaCo's C++ here)
            tmp="$(mktemp -d)"
            if ! "$PYTHON" -m pip download -q --no-deps --only-binary=:all: "placo==${PLACO_VERSION}" -d "$tmp"; then
                echo "placo: PyPI has no wheel of placo for $($PYTHON --version 2>&1) on $(uname -m)" >&2
                rm -rf "$tmp"
                exit 1
            fi
            ls "$tmp"
            rm -rf "$tmp"
            "$PYTHON" -m venv "$venv"
            "$venv/bin/python" -m pip install -q --upgrade pip
            # numpy: the worker's only other import
            "$venv/bin/python" -m pip install -q --only-binary=:all: "placo==${PLACO_VERSION}" numpy
            "$venv/bin/python" - <<'PY'
import placo, pinocchio, numpy, importlib.metadata as md
print("placo", md.version("placo"), "pin", pinocchio.__version__, "numpy", numpy.__version__)
PY
            ;;
        *)
            echo "unknown peer: $peer (known: placo)" >&2
            exit 2
            ;;
    esac
done
