#!/usr/bin/env bash
# Idempotent setup: .venv with pinned packages, nwm_msgs built into the venv prefix, nwm installed
# editable. Each step keeps a stamp (a hash of its inputs) in .venv/.nwm-stamps and is skipped when
# the stamp matches, so a second run changes no file in the venv. NWM_PYTHON picks the interpreter.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
VENV=$ROOT/.venv
STAMPS=$VENV/.nwm-stamps

die() { echo "nwm setup: $*" >&2; exit 1; }
say() { echo "nwm setup: $*"; }

# --- prerequisites -------------------------------------------------------------------------
PYTHON=""
for candidate in "${NWM_PYTHON:-}" python3.11 python3.12 python3; do
  [ -n "$candidate" ] && command -v "$candidate" >/dev/null 2>&1 || continue
  if "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] not in ((3, 11), (3, 12)))' 2>/dev/null; then
    PYTHON=$(command -v "$candidate"); break
  fi
done
[ -n "$PYTHON" ] || die "missing prerequisite: Python 3.11 or 3.12 (python3.11 / python3.12 on PATH)"
command -v cmake >/dev/null 2>&1 || die "missing prerequisite: cmake (apt-get install cmake)"
command -v cc >/dev/null 2>&1 || die "missing prerequisite: a C compiler 'cc' (apt-get install build-essential)"
command -v c++ >/dev/null 2>&1 || die "missing prerequisite: a C++ compiler 'c++' (apt-get install build-essential)"
command -v make >/dev/null 2>&1 || die "missing prerequisite: make (apt-get install make)"

stamp_matches() { [ -f "$STAMPS/$1" ] && [ "$(cat "$STAMPS/$1")" = "$2" ]; }
write_stamp() { mkdir -p "$STAMPS"; echo "$2" > "$STAMPS/$1"; }
hash_of() { cat "$@" | sha256sum | cut -d' ' -f1; }

# --- virtual environment and pinned packages -------------------------------------------------
if [ ! -x "$VENV/bin/python" ]; then
  say "creating $VENV with $PYTHON"
  "$PYTHON" -m venv "$VENV"
fi
PY=$VENV/bin/python
REQ_HASH=$( (hash_of requirements.txt requirements-build.txt; "$PY" -V) | sha256sum | cut -d' ' -f1)
if ! stamp_matches requirements "$REQ_HASH"; then
  say "installing pinned packages (requirements.txt, requirements-build.txt)"
  "$PY" -m pip install --quiet --disable-pip-version-check -r requirements.txt -r requirements-build.txt \
    2> >(grep -v "is ignored: it is neither a file nor a directory" >&2)
  write_stamp requirements "$REQ_HASH"
fi

# --- nwm_msgs: rosidl + plain CMake into the venv prefix -----------------------------------
"$PY" scripts/fix_ros_cmake_exports.py "$VENV"
MSG_HASH=$( (find msg_defs/nwm_msgs -type f | sort | xargs cat; echo "$REQ_HASH") | sha256sum | cut -d' ' -f1)
SITE=$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
if ! stamp_matches nwm_msgs "$MSG_HASH" || [ ! -d "$SITE/nwm_msgs" ]; then
  say "building nwm_msgs (rosidl, CMake) into $VENV"
  export AMENT_PREFIX_PATH=$VENV CMAKE_PREFIX_PATH=$VENV PATH=$VENV/bin:$PATH
  rm -rf build/nwm_msgs && mkdir -p build
  cmake -S msg_defs/nwm_msgs -B build/nwm_msgs -DCMAKE_INSTALL_PREFIX="$VENV" \
    -DPython3_EXECUTABLE="$PY" -DBUILD_TESTING=OFF > build/nwm_msgs.log 2>&1 \
    || die "configuring nwm_msgs failed; see build/nwm_msgs.log"
  cmake --build build/nwm_msgs -j"$(nproc)" >> build/nwm_msgs.log 2>&1 || die "building nwm_msgs failed; see build/nwm_msgs.log"
  cmake --install build/nwm_msgs >> build/nwm_msgs.log 2>&1 || die "installing nwm_msgs failed; see build/nwm_msgs.log"
  write_stamp nwm_msgs "$MSG_HASH"
fi

# --- this project, editable ------------------------------------------------------------------
PKG_HASH=$( (hash_of setup.py setup.cfg; echo "$REQ_HASH") | sha256sum | cut -d' ' -f1)
if ! stamp_matches nwm "$PKG_HASH"; then
  say "installing nwm (editable) with console scripts nwm, nwm_node"
  "$PY" -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e . \
    2> >(grep -v "is ignored: it is neither a file nor a directory" >&2)
  write_stamp nwm "$PKG_HASH"
fi
say "ready ($VENV)"
