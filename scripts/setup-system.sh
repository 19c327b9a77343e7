#!/usr/bin/env bash
# The system packages a fresh Debian/Ubuntu machine lacks for APRiL Lab, in one place: `make run`,
# `make test` and `.ci/run` call this. Mesa EGL renders MuJoCo headless, Chromium runs the browser
# tests (/usr/bin/chromium), fonts-dejavu-core gives the screenshots their glyphs, docker-compose
# validates docker-compose.yml (its test is skipped without it), postgresql gives the PostgreSQL
# tests and `april bench server` their initdb/pg_ctl (they start their own server in a temporary
# folder, as an unprivileged user when run as root; the package's own cluster is not used).
#
# As root with apt-get: installs what is missing. Otherwise: one line saying what to install, and
# exit 0 (the tests that need a missing package fail or skip with their own message); set
# APRIL_SETUP_STRICT=1 to exit 1 instead.
set -euo pipefail

PKGS=(libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 chromium fonts-dejavu-core docker-compose postgresql)
# shellcheck disable=SC2206  # APRIL_SETUP_PACKAGES: another list (tests), split on spaces
[ -n "${APRIL_SETUP_PACKAGES:-}" ] && PKGS=(${APRIL_SETUP_PACKAGES})

if ! command -v dpkg >/dev/null 2>&1; then
  echo "setup-system: not a Debian-like system; install Mesa EGL, Chromium (/usr/bin/chromium) and docker-compose yourself" >&2
  exit 0
fi
need=()
for pkg in "${PKGS[@]}"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || need+=("$pkg")
done
[ ${#need[@]} -eq 0 ] && exit 0

if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "setup-system: installing ${need[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${need[@]}"
  exit 0
fi
echo "setup-system: missing system packages; install them with: sudo apt-get install -y --no-install-recommends ${need[*]}" >&2
[ "${APRIL_SETUP_STRICT:-0}" = "1" ] && exit 1
exit 0
