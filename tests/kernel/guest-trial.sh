#!/bin/sh
# Runs inside the guest of tests/kernel/run.sh (busybox sh, cwd /results): the simulated
# machine and the recorder on a real SocketCAN interface, with can-utils' candump as an
# independent witness of the bus. Busybox's shell prefers its own applets, so iproute2 is
# called by its path.
set -u
IP=/usr/bin/ip
cfg=/files/trial.toml
$IP link add vcan0 type vcan && $IP link set vcan0 mtu 16 && $IP link set vcan0 up
$IP link add vcan1 type vcan && $IP link set vcan1 mtu 72 && $IP link set vcan1 up
$IP -d link show > links.txt 2>&1

# One trial: NAME, then the machine's extra arguments; INTERFACE_BOUNCE_AT (seconds after
# the recorder starts, empty for none) takes vcan0 down for 0.5 s.
# The witness must see every frame of the trial, from the first to the last, however slow
# the guest: the recorder starts only once candump's socket is bound (its receiver is in
# the kernel's list, /proc/net/can/rcvlist_all; from then on every frame on vcan0 is queued
# to it), and candump is not killed at the end (that would drop what it had not read yet)
# but ends by itself after WITNESS_QUIET_MS of silence, once it has read it all.
WITNESS_QUIET_MS=5000
witness_bound() {
  grep -q ' vcan0 ' /proc/net/can/rcvlist_all 2>/dev/null
}

trial() {
  name=$1; shift
  if witness_bound; then echo "a receiver on vcan0 before $name's witness" >&2; exit 1; fi
  candump -D -T "$WITNESS_QUIET_MS" -L -x vcan0 > "$name.candump" 2> "$name.candump.err" &
  witness=$!
  i=0
  until witness_bound; do
    i=$((i + 1))
    if [ "$i" -gt 600 ]; then echo "candump did not bind vcan0 in 30 s" >&2; exit 1; fi
    sleep 0.05
  done
  excavlog record --bus socketcan://vcan0 --duration 13 --config "$cfg" --out "$name" \
    > "$name.record.out" 2> "$name.record.err" &
  recorder=$!
  sleep 0.5
  excavlog machine --bus socketcan://vcan0 --config "$cfg" --enable-at 1 --duration 14 "$@" \
    > "$name.machine.out" 2> "$name.machine.err" &
  machine=$!
  if [ -n "${INTERFACE_BOUNCE_AT:-}" ]; then
    sleep "$INTERFACE_BOUNCE_AT"
    date +%s > "$name.down_at"
    $IP link set vcan0 down
    sleep 0.5
    $IP link set vcan0 up
    date +%s > "$name.up_at"
  fi
  wait $recorder; echo $? > "$name.record.rc"
  kill $machine 2>/dev/null; wait $machine; echo $? > "$name.machine.rc"
  wait $witness; echo $? > "$name.candump.rc"
}

INTERFACE_BOUNCE_AT= trial clean
INTERFACE_BOUNCE_AT=9.5 trial faults \
  --inject bad-crc@4 --inject enable-off@5:0.3 \
  --inject gyro-dropout@7:0.3 --inject enable-off@8:0.3 \
  --inject enable-off@11:0.3

# The recorder's own SocketCAN test (classic, extended, remote, FD, kernel timestamps),
# on the FD interface.
if [ -x /files/vcan-test ]; then
  EXCAVLOG_VCAN=vcan1 EXCAVLOG_VCAN_REQUIRED=1 /files/vcan-test --test-threads 1 > vcan-test.out 2>&1
  echo $? > vcan-test.rc
fi
echo done
