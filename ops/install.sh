#!/usr/bin/env bash
# Installs npidd, its clients and the ops files on this machine from source (run as root from the
# repo; on Debian 12 / Ubuntu 22.04+ prefer the packages: ops/package.sh, docs/real-hardware.md):
#   ops/install.sh [--config config/npidd-ned3pro.toml] [--prefix /usr/local]
# Builds release binaries, creates the npidd user, installs the systemd units, the udev rule,
# /etc/iceoryx2/iceoryx2.toml (root path /run/npid/iceoryx2) and /etc/npidd/ with the daemon
# config and the controller configs it names. It does not start anything.
set -euo pipefail
cd "$(dirname "$0")/.."
config=config/npidd-ned3pro.toml
prefix=/usr/local
while [ $# -gt 0 ]; do
    case "$1" in
        --config) config="$2"; shift 2 ;;
        --prefix) prefix="$2"; shift 2 ;;
        *) echo "usage: $0 [--config FILE] [--prefix DIR]" >&2; exit 2 ;;
    esac
done
[ "$(id -u)" = 0 ] || { echo "run as root" >&2; exit 1; }

cargo build --release --locked --workspace --bins
install -d "$prefix/bin"
for b in npidd npid npidctl npid-logger npid-supervisor npid-tuner dxl-sim; do
    if [ -x "target/release/$b" ]; then install -m 0755 "target/release/$b" "$prefix/bin/$b"; fi
done

if ! getent group dialout >/dev/null; then
    echo "the dialout group does not exist: creating it (npidd.service's SupplementaryGroups= needs it)" >&2
    groupadd --system dialout
fi
id npidd >/dev/null 2>&1 || useradd --system --no-create-home --shell /usr/sbin/nologin --groups dialout npidd

install -d /etc/iceoryx2
cargo run -q --release -p ipc --example iceoryx2_config -- /run/npid/iceoryx2/ > /etc/iceoryx2/iceoryx2.toml

install -d /etc/npidd
install -m 0644 "$config" /etc/npidd/npidd.toml
# The controller configs the daemon config names (relative to its folder).
for f in config/*.toml; do install -m 0644 "$f" /etc/npidd/; done
sed -i 's|^trip_file = .*|trip_file = "/var/lib/npidd/trip.json"|' /etc/npidd/npidd.toml

# The same unit templates as the Debian packages (ops/package.sh), with this prefix's paths.
for u in ops/systemd/*.service.in; do
    sed -e "s|@BINDIR@|$prefix/bin|g" -e "s|@DOCDIR@|$prefix/share/doc/npidd|g" "$u" \
        > "/etc/systemd/system/$(basename "$u" .in)"
    chmod 0644 "/etc/systemd/system/$(basename "$u" .in)"
done
install -m 0644 ops/udev/99-dynamixel-latency.rules /etc/udev/rules.d/
udevadm control --reload 2>/dev/null || true
udevadm trigger 2>/dev/null || true
systemctl daemon-reload 2>/dev/null || true
install -d "$prefix/share/doc/npidd"
install -m 0644 README.md docs/real-hardware.md "$prefix/share/doc/npidd/"
install -D -m 0644 ops/debian/npidd.tmpfiles /etc/tmpfiles.d/npidd.conf
systemd-tmpfiles --create npidd.conf 2>/dev/null || true
echo "installed. Check /etc/npidd/npidd.toml (port, model, IDs), then:"
echo "  systemctl enable --now npidd npid-supervisor npid-logger"
echo "  npidctl status; npidctl start; npidctl watch"
