#!/bin/sh
# Installs pmc on a cell PC (docs/deploy.md):
#   sudo deploy/install.sh [--dry-run] [--binary PATH] [--no-enable]
# creates the user and group pmc, installs the binary to /usr/local/bin/pmc, the configs
# rt-config/cell.toml and rt-config/pmc.toml to /etc/pmc (existing ones are kept), the units to
# /etc/systemd/system, /var/lib/pmc/recordings, and enables (not starts) pmc-executor.service.
# --dry-run prints every command instead of running it.
set -eu
DRY=0
ENABLE=1
ROOT=$(cd "$(dirname "$0")/.." && pwd)
BIN="$ROOT/target/release/pmc"
while [ $# -gt 0 ]; do
    case "$1" in
        --dry-run) DRY=1 ;;
        --no-enable) ENABLE=0 ;;
        --binary) shift; BIN="$1" ;;
        -h|--help) sed -n '2,8p' "$0"; exit 0 ;;
        *) echo "install.sh: unknown option $1" >&2; exit 2 ;;
    esac
    shift
done
run() {
    if [ "$DRY" = 1 ]; then echo "+ $*"; else "$@"; fi
}
if [ "$DRY" = 0 ] && [ "$(id -u)" != 0 ]; then
    echo "install.sh: run as root (or with --dry-run)" >&2; exit 1
fi
if [ "$DRY" = 0 ] && [ ! -x "$BIN" ]; then
    echo "install.sh: $BIN not found: cargo build --release first, or --binary PATH" >&2; exit 1
fi
if ! getent group pmc >/dev/null 2>&1; then run groupadd --system pmc; fi
if ! getent passwd pmc >/dev/null 2>&1; then
    run useradd --system --gid pmc --home-dir /var/lib/pmc --shell /usr/sbin/nologin pmc
fi
run install -D -m 0755 "$BIN" /usr/local/bin/pmc
run install -d -m 0755 /etc/pmc
for f in cell.toml pmc.toml; do
    if [ -e "/etc/pmc/$f" ]; then
        echo "keeping /etc/pmc/$f (new version: $ROOT/rt-config/$f)"
    else
        run install -m 0644 "$ROOT/rt-config/$f" "/etc/pmc/$f"
    fi
done
run install -d -o pmc -g pmc -m 0750 /var/lib/pmc /var/lib/pmc/recordings
run install -D -m 0644 "$ROOT/docs/deploy.md" /usr/local/share/doc/pmc/deploy.md
run install -D -m 0644 "$ROOT/deploy/pmc-tmpfiles.conf" /etc/tmpfiles.d/pmc.conf
run systemd-tmpfiles --create /etc/tmpfiles.d/pmc.conf
for u in pmc-executor.service pmc-record.service; do
    run install -m 0644 "$ROOT/deploy/$u" "/etc/systemd/system/$u"
done
run systemctl daemon-reload
if [ "$ENABLE" = 1 ]; then run systemctl enable pmc-executor.service; fi
echo "installed; start with: systemctl start pmc-executor (docs/deploy.md)"
