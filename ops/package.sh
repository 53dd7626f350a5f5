#!/usr/bin/env bash
# Builds the Debian packages npidd and npid-clients with cargo-deb:
#   ops/package.sh [--target TRIPLE]... [--all] [--jobs N]
# Default: this machine's architecture. --all: this machine's and aarch64-unknown-linux-gnu.
# Writes target/debian/<name>_<version>-1_<arch>.deb (DECISIONS.md "Packages"): npidd (the
# daemon, its unit, the udev rule, /etc/iceoryx2/iceoryx2.toml, /etc/npidd/) and npid-clients
# (npidctl, npid-supervisor, npid-logger, npid-tuner, npid, two units). dxl-sim is not packaged.
#
# One release build per target (`cargo build --release --locked`), then `cargo deb --no-build`.
# aarch64 is cross-built with Debian's gcc-aarch64-linux-gnu as the linker; where the Rust
# target or the cross linker is missing, it prints "SKIPPED arm64" and goes on (exit 0).
# Needs: cargo-deb (ops/test installs the pinned version), dpkg-dev.
set -euo pipefail
cd "$(dirname "$0")/.."

host="$(rustc -vV | sed -n 's/^host: //p')"
targets=()
jobs="${CARGO_BUILD_JOBS:-}"
while [ $# -gt 0 ]; do
    case "$1" in
        --target) targets+=("$2"); shift 2 ;;
        --all) targets+=("$host" aarch64-unknown-linux-gnu); shift ;;
        --jobs|-j) jobs="$2"; shift 2 ;;
        -h|--help) sed -n '2,12p' "$0"; exit 0 ;;
        *) echo "usage: $0 [--target TRIPLE]... [--all] [--jobs N]" >&2; exit 2 ;;
    esac
done
[ ${#targets[@]} -gt 0 ] || targets=("$host")

if ! cargo deb --version >/dev/null 2>&1; then
    echo "ops/package.sh: cargo-deb is missing: cargo install cargo-deb --locked --version 3.8.0" >&2
    exit 1
fi

# The crates whose binaries go into the packages.
crates=(-p npidd -p ctl -p logger -p supervisor -p tuner -p lab)
out=target/debian
stage=target/pkg-stage
mkdir -p "$out" "$stage"

# One unit template for ops/install.sh and the packages: the package's paths filled in.
for u in ops/systemd/*.service.in; do
    sed -e 's|@BINDIR@|/usr/bin|g' -e 's|@DOCDIR@|/usr/share/doc/npidd|g' "$u" \
        > "$stage/$(basename "$u" .in)"
done

skipped() {
    echo "" >&2
    echo "################################################################################" >&2
    echo "# SKIPPED arm64 ($1): $2" >&2
    echo "################################################################################" >&2
    echo "" >&2
}

for t in "${targets[@]}"; do
    case "$t" in
        x86_64-unknown-linux-gnu) arch=amd64 ;;
        aarch64-unknown-linux-gnu) arch=arm64 ;;
        *) echo "ops/package.sh: unsupported target $t (x86_64-unknown-linux-gnu, aarch64-unknown-linux-gnu)" >&2; exit 2 ;;
    esac
    env=()
    if [ "$t" != "$host" ]; then
        if [ "$arch" = arm64 ]; then
            if ! rustup target list --installed 2>/dev/null | grep -qx "$t"; then
                skipped "$t" "the Rust target is not installed (rustup target add $t)"
                continue
            fi
            if ! command -v aarch64-linux-gnu-gcc >/dev/null || [ ! -d /usr/aarch64-linux-gnu/include ]; then
                skipped "$t" "no cross linker/libc (apt-get install gcc-aarch64-linux-gnu libc6-dev-arm64-cross)"
                continue
            fi
            # iceoryx2's build scripts compile C and run bindgen for the target.
            env=(CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
                 CC_aarch64_unknown_linux_gnu=aarch64-linux-gnu-gcc
                 AR_aarch64_unknown_linux_gnu=aarch64-linux-gnu-ar
                 BINDGEN_EXTRA_CLANG_ARGS_aarch64_unknown_linux_gnu=--sysroot=/usr/aarch64-linux-gnu)
        else
            echo "ops/package.sh: cross-building for $t from $host is not set up" >&2; exit 2
        fi
    fi
    tflag=()
    [ "$t" = "$host" ] || tflag=(--target "$t")
    jflag=()
    [ -z "$jobs" ] || jflag=(-j "$jobs")
    start=$(date +%s)
    echo "# ops/package.sh: cargo build --release ${tflag[*]} ($arch)" >&2
    env "${env[@]}" cargo build --release --locked "${jflag[@]}" "${tflag[@]}" "${crates[@]}" --bins
    built=$(date +%s)
    for p in npidd ctl; do
        # --strip: the release profile keeps line tables (debug = 1) for the developers'
        # backtraces; the packages ship stripped binaries. The target's strip is
        # /usr/bin/aarch64-linux-gnu-strip for arm64 (binutils-aarch64-linux-gnu).
        env "${env[@]}" cargo deb --no-build --strip -p "$p" "${tflag[@]}" --output "$out/" >&2
    done
    echo "# ops/package.sh: $arch built in $((built - start)) s, packaged in $(( $(date +%s) - built )) s" >&2
    ls -l "$out"/*_"$arch".deb >&2
done
