#!/usr/bin/env bash
# The environment a native FMI host (ecos, Simulink, OpenModelica, a C++ master) needs to run
# cobot-observer's pythonfmu FMUs: this environment's bin first on PATH (the FMU's embedded
# Python finds its packages through the python3 on PATH) and libpython preloaded (the FMU
# binary does not link it), preferably through the pyinit shim, and a glibc malloc tunable:
# both keep hosts from dying at exit. Details: docs/interop.md.
#
#   bash scripts/native-host-env.sh [--no-shim] [--shell sh|powershell|cmd]   print the settings
#   source scripts/native-host-env.sh [--no-shim]                             apply them here
#
# Uses the active virtualenv, else the repository's .venv, else python3 on PATH.
_cobot_here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if [ -n "${VIRTUAL_ENV:-}" ] && [ -x "$VIRTUAL_ENV/bin/python" ]; then
    _cobot_py="$VIRTUAL_ENV/bin/python"
elif [ -x "$_cobot_here/.venv/bin/python" ]; then
    _cobot_py="$_cobot_here/.venv/bin/python"
else
    _cobot_py="$(command -v python3)"
fi
_cobot_main="import sys; from cobot_observer.cli import main; sys.exit(main(sys.argv[1:]))"
if [ "${BASH_SOURCE[0]}" != "$0" ]; then      # sourced: apply
    _cobot_env="$("$_cobot_py" -c "$_cobot_main" hosts env "$@")" || return 2
    eval "$(printf '%s\n' "$_cobot_env" | grep '^export ')"
    printf '%s\n' "$_cobot_env" | grep '^#' >&2
    unset _cobot_env _cobot_py _cobot_here _cobot_main
else
    exec "$_cobot_py" -c "$_cobot_main" hosts env "$@"
fi
