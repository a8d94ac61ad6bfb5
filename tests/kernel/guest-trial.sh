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
trial() {
  name=$1; shift
  candump -D -L -x vcan0 > "$name.candump" 2> "$name.candump.err" &
  witness=$!
  sleep 0.3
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
  sleep 0.2
  kill $witness; wait $witness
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
