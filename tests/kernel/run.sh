#!/usr/bin/env bash
# Boots Debian's own kernel under qemu with a small initramfs and runs a guest script
# there, on real SocketCAN (vcan) with can-utils, then brings its results back.
#
#   tests/kernel/run.sh GUEST_SCRIPT OUT_DIR [FILE...]
#
# The initramfs holds a static busybox, the kernel modules the guest needs (CAN, vcan,
# virtio), the release `excavlog` (stripped), can-utils' candump/cansend/cangen, iproute2's
# `ip`, the libraries `ldd` lists for them, the guest script as /scenario.sh and every
# FILE under /files/. The guest writes into /results; at the end /results is written as a
# tar archive onto a raw virtio disk, which this script unpacks into OUT_DIR (with the
# guest's console output as OUT_DIR/console.log and the script's exit status as
# OUT_DIR/status).
#
# Acceleration: TCG (software emulation) by default. KVM is used only when /dev/kvm exists
# and a short probe boot under KVM succeeds (a KVM boot can hang under nested
# virtualisation). EXCAVLOG_QEMU_ACCEL=tcg|kvm forces one.
#
# Exit status: 0 when the guest ran the script (whatever the script's own status, which is
# in OUT_DIR/status), 3 when the harness cannot run here (no qemu, no kernel image: it says
# why), 1 when the guest did not finish in time (EXCAVLOG_QEMU_TIMEOUT, default 300 s).
set -euo pipefail

here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
script="${1:?usage: run.sh GUEST_SCRIPT OUT_DIR [FILE...]}"
out="${2:?usage: run.sh GUEST_SCRIPT OUT_DIR [FILE...]}"
shift 2
timeout_s="${EXCAVLOG_QEMU_TIMEOUT:-300}"
bin="${EXCAVLOG_BIN:-$root/target/release/excavlog}"

cannot() { echo "kernel harness cannot run: $*" >&2; exit 3; }

command -v qemu-system-x86_64 >/dev/null || cannot "no qemu-system-x86_64 (Debian package qemu-system-x86)"
kernel="$(ls -1 /boot/vmlinuz-* 2>/dev/null | sort -V | tail -1 || true)"
[ -n "$kernel" ] && [ -r "$kernel" ] || cannot "no readable /boot/vmlinuz-* (Debian package linux-image-amd64)"
kver="${kernel#/boot/vmlinuz-}"
[ -d "/lib/modules/$kver" ] || cannot "no /lib/modules/$kver for $kernel"
busybox=/bin/busybox
[ -x "$busybox" ] && ! ldd "$busybox" >/dev/null 2>&1 \
  || cannot "no static /bin/busybox (Debian package busybox-static)"
for t in candump cansend cangen; do
  command -v "$t" >/dev/null || cannot "no $t (Debian package can-utils)"
done
command -v ip >/dev/null || cannot "no ip (Debian package iproute2)"
[ -x "$bin" ] || cannot "no excavlog binary at $bin (cargo build --release first)"
[ -r "$script" ] || cannot "no guest script $script"

work="$(mktemp -d "${TMPDIR:-/tmp}/excavlog-kernel.XXXXXX")"
trap 'rm -rf "$work"' EXIT
ird="$work/initramfs"
mkdir -p "$ird"/{bin,sbin,usr/bin,lib,lib64,proc,sys,dev,tmp,results,files,etc}

# Programs and the libraries they load.
copy_with_libs() {
  local src="$1" dst="$2"
  install -D -m 0755 "$src" "$ird$dst"
  ldd "$src" 2>/dev/null | awk '/=>/ {print $3} /^[ \t]*\/lib/ {print $1}' | while read -r lib; do
    [ -n "$lib" ] && [ -e "$lib" ] || continue
    install -D -m 0755 "$(readlink -f "$lib")" "$ird$lib"
  done
}
install -m 0755 "$busybox" "$ird/bin/busybox"
strip -o "$work/excavlog" "$bin"
copy_with_libs "$work/excavlog" /usr/bin/excavlog
for t in candump cansend cangen; do copy_with_libs "$(command -v "$t")" "/usr/bin/$t"; done
copy_with_libs "$(command -v ip)" /usr/bin/ip
install -m 0755 "$script" "$ird/scenario.sh"
for f in "$@"; do
  [ -e "$f" ] || cannot "no file $f to bring into the guest"
  install -m 0755 "$f" "$ird/files/$(basename "$f")"
done

# Kernel modules, in load order.
mods=""
for m in can can-raw can-dev vcan virtio_pci virtio_blk; do
  for ko in $(modprobe -S "$kver" --show-depends "$m" 2>/dev/null | awk '$1 == "insmod" {print $2}'); do
    case " $mods " in *" $ko "*) ;; *) mods="$mods $ko" ;; esac
  done
done
[ -n "$mods" ] || cannot "modprobe --show-depends found no CAN modules for $kver"
for ko in $mods; do install -D -m 0644 "$ko" "$ird$ko"; done

cat > "$ird/init" <<EOF
#!/bin/busybox sh
/bin/busybox --install -s /bin
export PATH=/usr/bin:/bin:/sbin
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
mount -t tmpfs tmpfs /tmp
ip link set lo up
for ko in $mods; do insmod "\$ko" || echo "insmod \$ko failed"; done
echo "== guest: kernel \$(uname -r), \$(nproc) CPU"
cd /results
sh /scenario.sh > /results/guest.log 2>&1
echo \$? > /results/status
echo "== guest: scenario exit \$(cat /results/status)"
tar -cf /dev/vda -C /results . && sync
echo "== guest: results written"
poweroff -f
EOF
chmod 0755 "$ird/init"
(cd "$ird" && find . | cpio -o -H newc --quiet | gzip -1 > "$work/initramfs.cpio.gz")

disk="$work/results.img"
truncate -s 512M "$disk"

boot() { # ACCEL TIMEOUT CONSOLE
  timeout --kill-after=5 "$2" qemu-system-x86_64 -accel "$1" -m 2048 -smp 2 -nographic -no-reboot \
    -kernel "$kernel" -initrd "$work/initramfs.cpio.gz" \
    -append "console=ttyS0 panic=-1 quiet loglevel=3" \
    -drive "file=$disk,format=raw,if=virtio" -nic none > "$3" 2>&1
}

accel="${EXCAVLOG_QEMU_ACCEL:-}"
if [ -z "$accel" ]; then
  accel=tcg
  if [ -w /dev/kvm ]; then
    # A probe boot with a scenario that does nothing: KVM only if it finishes quickly.
    cp "$ird/scenario.sh" "$work/scenario.keep"
    echo "true" > "$ird/scenario.sh"
    (cd "$ird" && find . | cpio -o -H newc --quiet | gzip -1 > "$work/probe.cpio.gz")
    cp "$work/scenario.keep" "$ird/scenario.sh"
    if timeout --kill-after=2 20 qemu-system-x86_64 -accel kvm -m 512 -nographic -no-reboot \
        -kernel "$kernel" -initrd "$work/probe.cpio.gz" -append "console=ttyS0 panic=-1 quiet" \
        -drive "file=$disk,format=raw,if=virtio" -nic none 2>&1 | grep -q "results written"; then
      accel=kvm
    fi
  fi
fi
echo "kernel harness: $kernel, accel $accel, timeout ${timeout_s}s" >&2

mkdir -p "$out"
start=$(date +%s)
rc=0
boot "$accel" "$timeout_s" "$out/console.log" || rc=$?
echo "kernel harness: guest ran $(( $(date +%s) - start )) s (qemu exit $rc)" >&2
if ! grep -q "results written" "$out/console.log"; then
  echo "kernel harness: the guest did not finish (see $out/console.log):" >&2
  tail -20 "$out/console.log" >&2
  exit 1
fi
tar -xf "$disk" -C "$out"
echo "kernel harness: scenario exit $(cat "$out/status"); results in $out" >&2
