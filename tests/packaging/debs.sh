#!/usr/bin/env bash
# Checks the .deb files in target/debian/ (ops/package.sh writes them) without installing
# anything on this machine: metadata, contents and conffiles, the binaries' architecture and
# glibc needs, `systemd-analyze verify` on the units in an extracted root (dpkg-deb -x), the
# maintainer scripts run against stand-ins of adduser/deb-systemd-helper/systemctl/udevadm that
# record their calls, dpkg's and the preinst's refusal of a foreign architecture, and lintian.
#   tests/packaging/debs.sh [DEB...]
# Prints "N passed, N failed" at the end; exits 1 on any failure.
set -uo pipefail
cd "$(dirname "$0")/../.."

pass=0
fail=0
ok() { pass=$((pass + 1)); echo "ok   $*"; }
bad() { fail=$((fail + 1)); echo "FAIL $*"; }
check() { local what="$1"; shift; if "$@"; then ok "$what"; else bad "$what"; fi; }
has() { grep -q -- "$2" <<<"$1"; }   # has TEXT PATTERN
lacks() { ! grep -q -- "$2" <<<"$1"; }

debs=("$@")
[ ${#debs[@]} -gt 0 ] || debs=(target/debian/*.deb)
[ -e "${debs[0]}" ] || { echo "no .deb in target/debian: run ops/package.sh first" >&2; exit 1; }

work="$(mktemp -d /tmp/npid-debs.XXXXXX)"
trap 'rm -rf "$work"' EXIT
host_arch="$(dpkg --print-architecture)"
version="$(sed -n 's/^version = "\(.*\)"/\1/p' Cargo.toml | head -n 1)"

# The highest GLIBC_x.y symbol version a binary needs.
glibc_need() {
    readelf -W --version-info "$1" 2>/dev/null | grep -o 'GLIBC_[0-9.]*' | sed 's/GLIBC_//' \
        | sort -t. -k1,1n -k2,2n -u | tail -n 1
}
version_le() { [ "$(printf '%s\n%s\n' "$1" "$2" | sort -V | head -n 1)" = "$1" ]; }

# Stand-ins for the commands the maintainer scripts call: each records its arguments.
shims="$work/shims"
mkdir -p "$shims"
for c in adduser addgroup deb-systemd-helper deb-systemd-invoke systemctl udevadm systemd-tmpfiles invoke-rc.d service; do
    cat >"$shims/$c" <<EOF
#!/bin/sh
echo "$c \$*" >>"\$SHIM_LOG"
exit 0
EOF
    chmod +x "$shims/$c"
done
# getent: the npidd user is absent; the dialout group exists unless SHIM_NO_DIALOUT=1.
cat >"$shims/getent" <<'EOF'
#!/bin/sh
echo "getent $*" >>"$SHIM_LOG"
if [ "$1" = group ] && [ "$2" = dialout ] && [ "${SHIM_NO_DIALOUT:-}" != 1 ]; then echo "dialout:x:20:"; exit 0; fi
exit 2
EOF
cat >"$shims/dpkg" <<'EOF'
#!/bin/sh
[ "$1" = --print-architecture ] && { echo "${SHIM_ARCH:-amd64}"; exit 0; }
exit 1
EOF
chmod +x "$shims/getent" "$shims/dpkg"
run_script() { # run_script LOG SCRIPT ARGS...: the script with the stand-ins first on PATH
    local log="$1" script="$2"; shift 2
    : >"$log"
    SHIM_LOG="$log" PATH="$shims:/usr/bin:/bin" sh "$script" "$@"
}

for deb in "${debs[@]}"; do
    base="$(basename "$deb")"
    echo "# $base"
    name="$(dpkg-deb -f "$deb" Package)"
    arch="$(dpkg-deb -f "$deb" Architecture)"
    ver="$(dpkg-deb -f "$deb" Version)"
    check "$base: file name is <name>_<ver>-1_<arch>.deb" test "$base" = "${name}_${version}-1_${arch}.deb"
    check "$base: version $version-1" test "$ver" = "$version-1"
    # The oldest target (Ubuntu 22.04) has glibc 2.35, Debian 12 has 2.36.
    libc_dep="$(dpkg-deb -f "$deb" Depends | sed -n 's/.*libc6 (>= \([0-9.]*\)).*/\1/p')"
    check "$base: depends on libc6 (>= ${libc_dep:-?}), at most Ubuntu 22.04's 2.35" version_le "${libc_dep:-9}" 2.35
    root="$work/root-$name-$arch"
    ctrl="$work/ctrl-$name-$arch"
    mkdir -p "$root" "$ctrl"
    dpkg-deb -x "$deb" "$root"
    dpkg-deb -e "$deb" "$ctrl"
    case "$arch" in
        amd64) machine="X86-64" ;;
        arm64) machine="AArch64" ;;
        *) machine="?" ;;
    esac
    case "$name" in
        npidd)
            bins=(npidd)
            units=(npidd.service)
            want=(/usr/bin/npidd /lib/systemd/system/npidd.service
                  /lib/udev/rules.d/99-dynamixel-latency.rules /usr/lib/tmpfiles.d/npidd.conf
                  /etc/iceoryx2/iceoryx2.toml /etc/npidd/npidd.toml /etc/npidd/headline.toml
                  /usr/share/doc/npidd/copyright /usr/share/doc/npidd/changelog.Debian.gz)
            ;;
        npid-clients)
            bins=(npidctl npid-supervisor npid-logger npid-tuner npid)
            units=(npid-supervisor.service npid-logger.service)
            want=(/lib/systemd/system/npid-supervisor.service /lib/systemd/system/npid-logger.service
                  /usr/share/doc/npid-clients/copyright)
            check "$base: depends on npidd of the same version" sh -c "dpkg-deb -f '$deb' Depends | grep -q 'npidd (= $version-1)'"
            ;;
        *) bad "$base: unknown package $name"; continue ;;
    esac
    for f in "${want[@]}"; do check "$base: has $f" test -f "$root$f"; done
    check "$base: no dxl-sim" test ! -e "$root/usr/bin/dxl-sim"
    for b in "${bins[@]}"; do
        f="$root/usr/bin/$b"
        check "$base: $b is an ELF for $machine" sh -c "readelf -h '$f' | grep -q 'Machine:.*$( [ "$machine" = X86-64 ] && echo 'X86-64' || echo 'AArch64')'"
        check "$base: $b is stripped" sh -c "! readelf -S '$f' | grep -qE '\.debug_(info|line)'"
        need="$(glibc_need "$f")"
        check "$base: $b needs glibc $need, within the package's Depends (libc6 >= $libc_dep)" version_le "$need" "$libc_dep"
        extra="$(readelf -d "$f" | sed -n 's/.*Shared library: \[\(.*\)\]/\1/p' \
            | grep -vxE 'libc\.so\.6|libm\.so\.6|libgcc_s\.so\.1|libpthread\.so\.0|libdl\.so\.2|librt\.so\.1|ld-linux-(x86-64|aarch64)\.so\.[12]' || true)"
        check "$base: $b links only glibc and libgcc_s (extra: ${extra:-none})" test -z "$extra"
    done
    # Conffiles: everything under /etc, i.e. /etc/npidd/* (and iceoryx2's system-wide file).
    etc_files="$(cd "$root" && find etc -type f 2>/dev/null | sed 's|^|/|' | sort)"
    conf="$(sort "$ctrl/conffiles" 2>/dev/null)"
    check "$base: every /etc file is a conffile" test "$etc_files" = "$conf"
    if [ "$name" = npidd ]; then
        check "$base: /etc/npidd/npidd.toml is a conffile" grep -qx /etc/npidd/npidd.toml "$ctrl/conffiles"
        check "$base: the default config's trip file is in the StateDirectory" grep -q '^trip_file = "/var/lib/npidd/' "$root/etc/npidd/npidd.toml"
        check "$base: the controller the default config names is shipped" test -f "$root/etc/npidd/$(sed -n 's/^controller = "\(.*\)"/\1/p' "$root/etc/npidd/npidd.toml")"
    fi
    # Units: the template filled in, paths that exist in the package.
    for u in "${units[@]}"; do
        uf="$root/lib/systemd/system/$u"
        check "$base: $u has no template placeholder" sh -c "! grep -q @ '$uf'"
        exe="$(sed -n 's/^ExecStart=\([^ ]*\).*/\1/p' "$uf")"
        check "$base: $u ExecStart=$exe is in a package" sh -c "test -x '$root$exe' || test -x '$work/root-npidd-$arch$exe'"
    done
    if [ "$name" = npidd ]; then
        check "$base: npidd.service Restart=on-failure, RestartPreventExitStatus=2 3 8" sh -c \
            "grep -qx 'Restart=on-failure' '$root/lib/systemd/system/npidd.service' && grep -qx 'RestartPreventExitStatus=2 3 8' '$root/lib/systemd/system/npidd.service'"
    fi

    # systemd-analyze verify in the extracted root (both packages' files for the clients' units,
    # which order themselves after npidd.service). A unit naming a missing binary fails here.
    if command -v systemd-analyze >/dev/null; then
        vroot="$work/verify-$arch"
        mkdir -p "$vroot/lib/systemd"
        # The host's own units (targets such as sysinit.target) under the package's files.
        [ -d /lib/systemd/system ] && cp -a /lib/systemd/system "$vroot/lib/systemd/"
        cp -a "$root/." "$vroot/"
        for u in "${units[@]}"; do
            # Any message (a parse warning too) is a failure; a missing ExecStart binary is rc 1.
            out="$(cd "$vroot" && systemd-analyze verify --root="$vroot" "/lib/systemd/system/$u" 2>&1)"
            rc=$?
            if [ $rc -eq 0 ] && [ -z "$out" ]; then ok "$base: systemd-analyze verify $u"; else bad "$base: systemd-analyze verify $u (rc $rc): $out"; fi
        done
    else
        bad "$base: systemd-analyze is missing (apt-get install systemd)"
    fi

    # Maintainer scripts against the stand-ins.
    log="$work/log"
    if [ "$name" = npidd ]; then
        out="$(run_script "$log" "$ctrl/postinst" configure "" 2>&1)"
        check "$base: postinst configure succeeds" test $? -eq 0
        check "$base: postinst creates the npidd system user" grep -q '^adduser .*--system.*--group.* npidd$' "$log"
        check "$base: postinst adds npidd to dialout" grep -qx 'adduser --quiet npidd dialout' "$log"
        check "$base: postinst enables npidd.service" grep -qx 'deb-systemd-helper enable npidd.service' "$log"
        check "$base: postinst starts nothing" sh -c "! grep -qE 'start|restart|deb-systemd-invoke|invoke-rc.d|service ' '$log'"
        check "$base: postinst says it did not start the daemon" has "$out" 'not started'
        out="$(SHIM_NO_DIALOUT=1 run_script "$log" "$ctrl/postinst" configure "" 2>&1)"
        check "$base: no dialout group: postinst creates it" grep -qx 'addgroup --quiet --system dialout' "$log"
        check "$base: no dialout group: postinst says so" has "$out" 'dialout group does not exist'
        run_script "$log" "$ctrl/prerm" remove >/dev/null 2>&1
        check "$base: prerm remove stops nothing (the actuator is left as it is)" sh -c "! grep -qE 'stop|kill|deb-systemd-invoke' '$log'"
        run_script "$log" "$ctrl/postrm" remove >/dev/null 2>&1
        check "$base: postrm remove stops nothing" sh -c "! grep -qE 'stop|kill|deb-systemd-invoke' '$log'"
        run_script "$log" "$ctrl/postrm" purge >/dev/null 2>&1
        check "$base: postrm purge forgets the unit's enablement" grep -qx 'deb-systemd-helper purge npidd.service' "$log"
        # A package of another architecture: the preinst refuses it, naming both.
        other=arm64; [ "$arch" = arm64 ] && other=amd64
        out="$(SHIM_ARCH=$other DPKG_MAINTSCRIPT_ARCH=$arch run_script "$log" "$ctrl/preinst" install 2>&1)"
        rc=$?
        check "$base: preinst refuses $arch on $other" test "$rc" -ne 0
        check "$base: preinst names both architectures" has "$out" "built for $arch, but this machine is $other"
        SHIM_ARCH=$arch DPKG_MAINTSCRIPT_ARCH=$arch run_script "$log" "$ctrl/preinst" install >/dev/null 2>&1
        check "$base: preinst accepts $arch on $arch" test $? -eq 0
    else
        run_script "$log" "$ctrl/postinst" configure "" >/dev/null 2>&1
        check "$base: postinst enables the supervisor and logger units" sh -c \
            "grep -qx 'deb-systemd-helper enable npid-supervisor.service' '$log' && grep -qx 'deb-systemd-helper enable npid-logger.service' '$log'"
        check "$base: postinst starts nothing" sh -c "! grep -qE 'start|deb-systemd-invoke' '$log'"
    fi

    # dpkg itself, on an empty private database (nothing is installed): a foreign architecture
    # is refused with dpkg's own message.
    if [ "$arch" != "$host_arch" ]; then
        adm="$work/dpkg-$arch"
        mkdir -p "$adm/updates" "$adm/info" "$work/inst-$arch"
        : >"$adm/status"; : >"$adm/available"
        out="$(dpkg --admindir="$adm" --instdir="$work/inst-$arch" --force-not-root --dry-run -i "$deb" 2>&1)"
        check "$base: dpkg refuses it on $host_arch ($(grep -o 'package architecture.*' <<<"$out" | head -n 1))" \
            has "$out" "package architecture ($arch) does not match system ($host_arch)"
    fi

    # lintian on the .deb file: no error; every warning is one of the justified ones
    # (tests/packaging/lintian-justified.txt, with the reasons).
    if command -v lintian >/dev/null; then
        lint="$(lintian --no-cfg "$deb" 2>&1 | grep -v 'running with root privileges')"
        [ -z "$lint" ] || sed 's/^/    lintian: /' <<<"$lint"
        check "$base: lintian reports no error" lacks "$lint" '^E:'
        unjustified=""
        for tag in $(sed -n 's/^W: [^:]*: \([^ ]*\).*/\1/p' <<<"$lint" | sort -u); do
            grep -q "^$tag " tests/packaging/lintian-justified.txt || unjustified="$unjustified $tag"
        done
        check "$base: every lintian warning is justified (unjustified:${unjustified:- none})" test -z "$unjustified"
    else
        bad "$base: lintian is missing (apt-get install lintian)"
    fi
done

echo "$pass passed, $fail failed"
[ "$fail" -eq 0 ]
