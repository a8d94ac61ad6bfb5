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

# One trial: NAME, IFACE, the recorder's DURATION [s], then the machine's extra arguments;
# INTERFACE_BOUNCE_AT (seconds after the recorder starts, empty for none) takes IFACE down
# for 0.5 s; THIRD_NODE (a function, empty for none) runs beside them as another node.
#
# The witness must see every frame of the trial, from the first to the last, however slow
# the guest: the recorder starts only once candump's socket is bound (its receiver is in
# the kernel's list, /proc/net/can/rcvlist_all; from then on every frame on the interface
# is queued to it), and candump is not killed at the end (that would drop what it had not
# read yet) but ends by itself after WITNESS_QUIET_MS of silence, once it has read it all.
WITNESS_QUIET_MS=5000
witness_bound() {
  grep -q " $1 " /proc/net/can/rcvlist_all 2>/dev/null
}

trial() {
  name=$1; iface=$2; duration=$3; shift 3
  if witness_bound "$iface"; then echo "a receiver on $iface before $name's witness" >&2; exit 1; fi
  # Every frame (filter 0:0) and every error frame (error mask #FFFFFFFF; candump's -e
  # cannot go with the log format -L).
  candump -D -T "$WITNESS_QUIET_MS" -L -x "$iface,0:0,#FFFFFFFF" > "$name.candump" 2> "$name.candump.err" &
  witness=$!
  i=0
  until witness_bound "$iface"; do
    i=$((i + 1))
    if [ "$i" -gt 600 ]; then echo "candump did not bind $iface in 30 s" >&2; exit 1; fi
    sleep 0.05
  done
  excavlog record --bus "socketcan://$iface" --duration "$duration" --config "$cfg" --out "$name" \
    > "$name.record.out" 2> "$name.record.err" &
  recorder=$!
  sleep 0.5
  excavlog machine --bus "socketcan://$iface" --config "$cfg" --enable-at 1 --duration "$((duration + 1))" "$@" \
    > "$name.machine.out" 2> "$name.machine.err" &
  machine=$!
  third=
  if [ -n "${THIRD_NODE:-}" ]; then
    "$THIRD_NODE" "$iface" > "$name.third.out" 2>&1 &
    third=$!
  fi
  if [ -n "${INTERFACE_BOUNCE_AT:-}" ]; then
    sleep "$INTERFACE_BOUNCE_AT"
    date +%s > "$name.down_at"
    if [ -n "${INTERFACE_DELETE:-}" ]; then
      # Deleted and created again (a USB adapter unplugged and replugged): every socket
      # on it is unbound for good and must be opened again.
      $IP link del "$iface"
      sleep 0.5
      $IP link add "$iface" type vcan && $IP link set "$iface" up
    else
      $IP link set "$iface" down
      sleep 0.5
      $IP link set "$iface" up
    fi
    date +%s > "$name.up_at"
  fi
  wait $recorder; echo $? > "$name.record.rc"
  if [ -n "$third" ]; then wait $third; echo $? > "$name.third.rc"; fi
  kill $machine 2>/dev/null; wait $machine; echo $? > "$name.machine.rc"
  wait $witness; echo $? > "$name.candump.rc"
}

# Another node on the FD bus: CAN FD frames of several lengths, with and without BRS and
# ESI, standard and extended, then an error frame (as an interface reports a controller
# problem; vcan cannot have real ones, but delivers this one as the kernel would).
fd_node() {
  sleep 2
  cansend "$1" '321##0112233445566778899AABBCC' &&
  cansend "$1" '322##100112233445566778899AABBCCDDEEFF' &&
  cansend "$1" '12345678##3000102030405060708090A0B0C0D0E0F101112131415161718191A1B1C1D1E1F202122232425262728292A2B2C2D2E2F303132333435363738393A3B3C3D3E3F' &&
  cansend "$1" '323##2DEADBEEF' &&
  sleep 0.5 &&
  cansend "$1" '20000004#0004000000000000'
}

INTERFACE_BOUNCE_AT= THIRD_NODE= trial clean vcan0 13
INTERFACE_BOUNCE_AT=9.5 THIRD_NODE= trial faults vcan0 13 \
  --inject bad-crc@4 --inject enable-off@5:0.3 \
  --inject gyro-dropout@7:0.3 --inject enable-off@8:0.3 \
  --inject enable-off@11:0.3
INTERFACE_BOUNCE_AT= THIRD_NODE=fd_node trial fd vcan1 4
# vcan2 deleted and created again 2 s in: recorder and machine both come back (the witness
# is bound to the first vcan2 only, so it is not compared).
$IP link add vcan2 type vcan && $IP link set vcan2 up
INTERFACE_BOUNCE_AT=2 INTERFACE_DELETE=1 THIRD_NODE= trial relink vcan2 6

# The recorder's own SocketCAN test (classic, extended, remote, FD, kernel timestamps),
# on the FD interface.
if [ -x /files/vcan-test ]; then
  EXCAVLOG_VCAN=vcan1 EXCAVLOG_VCAN_REQUIRED=1 /files/vcan-test --test-threads 1 > vcan-test.out 2>&1
  echo $? > vcan-test.rc
fi
echo done
