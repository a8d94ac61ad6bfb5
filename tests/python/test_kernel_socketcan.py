"""SocketCAN on a real Linux kernel (issue 9): `tests/kernel/run.sh` boots Debian's kernel
under qemu with vcan and can-utils, and `tests/kernel/guest-trial.sh` runs the simulated
machine (`excavlog machine --bus socketcan://vcan0`) and two 13 s recorder trials
(`excavlog record --bus socketcan://vcan0`) there, with `candump -L -x vcan0` as an
independent witness of the bus: a clean trial, and one with a bad CRC and a gyro dropout
from the machine and vcan0 taken down and up mid-trial. The recorder's own SocketCAN test
(classic, extended, remote and FD frames, kernel timestamps) runs on the FD interface
vcan1. Here, on the host, we check what came back.

Real-time figures are not judged: under software emulation (TCG) the guest's loop misses
many deadlines (hundreds per trial, lateness up to ~170 ms). So the recorder's staleness
limits are widened in the guest's trial (10 gyro periods, 50 operator periods) and the
scores of the clean trial are held to a tolerance that covers late ticks (see
`SCORE_TOLERANCE`); the open-loop replay of the recorded log must still be bit-exact,
which no amount of lateness can excuse.

Needs: qemu-system-x86, linux-image-amd64, busybox-static, can-utils, iproute2 (Debian),
and python-can, mcap, mcap-protobuf-support (PyPI).
"""

import json
import math
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from analysis_helpers import REPO, excavlog_bin, run

can = pytest.importorskip("can")
mcap_reader = pytest.importorskip("mcap.reader")
decoder = pytest.importorskip("mcap_protobuf.decoder")

RECORDER_TX = {0x200, 0x7A0}  # spool command and recorder heartbeat
SPOOL = 0x200
# The clean trial's 90° segment against `excavlog sim --td-hat 0.3` on the host. Late
# ticks (TCG) hold the previous command longer, which roughly doubles sigma_rms and u_tv
# in measured runs (sigma_rms 0.022 vs 0.012, u_tv 3.1 vs 1.2); the bounds leave room for
# that and still fail a trial that does not reach, slide or settle (a broken frame
# conversion gives garbage velocities and a latched fault within one tick).
# `t_reach` is not compared: it is the first tick inside the 0.01 rad band, and sigma
# crosses that band in about 14 ms, so one late tick there (TCG) skips it and `t_reach`
# jumps by 0.5 s (seen in 2 of 9 runs: 2.10 and 2.03 against 1.59). The time sigma crosses
# the switching surface, interpolated between ticks, is continuous in the timing: 1.594 to
# 1.609 s after the engage in nine guest runs, against 1.597 s in `sim`.
SCORE_TOLERANCE = {"sigma_rms": 3.0, "u_tv": 4.0, "t_cross_s": 0.05, "final_error_rad": 0.5 * 3.14159 / 180}


def vcan_test_binary():
    """The recorder's vcan test executable, as cargo built it."""
    out = subprocess.run(
        ["cargo", "test", "--release", "-p", "recorder", "--test", "vcan", "--no-run",
         "--message-format=json"],
        cwd=REPO, check=True, capture_output=True, text=True,
    ).stdout
    for line in out.splitlines():
        m = json.loads(line)
        if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["name"] == "vcan":
            return Path(m["executable"])
    raise AssertionError("cargo did not name the vcan test executable")


@pytest.fixture(scope="module")
def guest(tmp_path_factory):
    d = tmp_path_factory.mktemp("kernel")
    shipped = (REPO / "recorder" / "trials" / "sim-paper-b.toml").read_text()
    trial = shipped.replace("stale_periods = 2", "stale_periods = 10\noperator_timeout_periods = 50")
    assert trial != shipped
    (d / "trial.toml").write_text(trial)
    shutil.copy(vcan_test_binary(), d / "vcan-test")
    out = d / "out"
    env = dict(os.environ, EXCAVLOG_BIN=str(excavlog_bin()))
    r = subprocess.run(
        ["bash", str(REPO / "tests" / "kernel" / "run.sh"), str(REPO / "tests" / "kernel" / "guest-trial.sh"),
         str(out), str(d / "trial.toml"), str(d / "vcan-test")],
        env=env, capture_output=True, text=True, timeout=900,
    )
    if r.returncode == 3:
        pytest.skip(r.stderr.strip())
    assert r.returncode == 0, r.stderr + (out / "console.log").read_text(errors="replace") if (out / "console.log").exists() else r.stderr
    assert (out / "status").read_text().strip() == "0", (out / "guest.log").read_text()
    return out


def topics(path):
    got = {}
    with open(path, "rb") as f:
        r = mcap_reader.make_reader(f, decoder_factories=[decoder.DecoderFactory()])
        # File order: the order the recorder read (and sent) them.
        for _, channel, message, proto in r.iter_decoded_messages(log_time_order=False):
            got.setdefault(channel.topic, []).append((message.log_time, proto))
    return got


def the_log(guest, name):
    logs = sorted((guest / name).glob("*.mcap"))
    assert len(logs) == 1, logs
    assert not list((guest / name).glob("*.partial")), "a log left unfinished"
    return logs[0]


def rc(guest, what):
    return int((guest / f"{what}.rc").read_text())


def key_msg(m):
    return (m.arbitration_id, m.is_extended_id, bytes(m.data), m.is_fd, m.is_remote_frame, m.is_error_frame,
            m.bitrate_switch, m.error_state_indicator)


def key_rec(f):
    return (f.id, f.extended, bytes(f.data), f.fd, f.rtr, f.error, f.brs, f.esi)


def error_lines(guest, name):
    """(timestamp, class bits, data) of the error frames in a candump file, read from the
    text: python-can's reader keeps an error frame's class and data only for bus errors
    (CAN_ERR_BUSERROR) and reads the others as data frames."""
    out = []
    for line in (guest / f"{name}.candump").read_text().splitlines():
        ts, _iface, frame = line.split()[:3]
        can_id, _, data = frame.partition("#")
        if len(can_id) == 8 and int(can_id, 16) & 0x2000_0000:
            out.append((float(ts.strip("()")), int(can_id, 16) & 0x1FFF_FFFF, bytes.fromhex(data)))
    return out


def witness(guest, name):
    """The witness's frames as python-can reads them, error frames left out (see
    `error_lines`)."""
    errors = {round(ts, 6) for ts, _, _ in error_lines(guest, name)}
    msgs = [m for m in can.CanutilsLogReader(guest / f"{name}.candump") if round(m.timestamp, 6) not in errors]
    assert msgs, f"candump saw nothing in {name}"
    return msgs


def outages(t):
    """(start, end) log times of the recorder's bus outages: from each bus failure fault to
    the note that the bus was re-opened."""
    spans, start = [], None
    for lt, f in t.get("/fault", []):
        # (An error frame from the interface disarms too, but the bus stays up.)
        if f.code in (1 << 7, 1 << 9) and f.latched and start is None and "error frame" not in f.cause:
            start = lt
        elif "re-opened" in f.cause and start is not None:
            spans.append((start, lt))
            start = None
    if start is not None:
        spans.append((start, float("inf")))
    return spans


@pytest.mark.parametrize("name", ["clean", "faults", "fd"])
def test_recorded_frames_equal_the_witness(guest, name):
    assert rc(guest, f"{name}.record") == 0, (guest / f"{name}.record.err").read_text()
    # The witness was bound before the recorder started and ended by itself once the bus
    # fell silent (guest-trial.sh), so it holds the whole trial.
    assert rc(guest, f"{name}.candump") == 0, (guest / f"{name}.candump.err").read_text()
    t = topics(the_log(guest, name))
    w = witness(guest, name)
    # Sent: the recorder logs a sent frame when the kernel hands it back (its own-message
    # echo), with the echo's stamp; one never handed back is logged with stamp 0. Every
    # frame the witness saw from the recorder is in its log, in order, the same (IDs,
    # data, flags); every confirmed one is on the bus, stamped as the witness stamped it
    # (the same skb, within 1 ms); unconfirmed ones come only around a bus outage.
    # The outage as the bus saw it, too: a gap in the witness's traffic (the machine's
    # gyro alone is 100 Hz). The recorder's own record of it starts when it notices the
    # failure, which in a TCG guest can be well after a frame sent into the dead link.
    stamps = sorted(m.timestamp for m in w)
    spans = outages(t) + [(a * 1e9, b * 1e9) for a, b in zip(stamps, stamps[1:]) if b - a > 0.1]

    def near_outage(ns):
        return any(a - 20e6 <= ns <= b + 20e6 for a, b in spans)

    w_tx = [m for m in w if m.arbitration_id in RECORDER_TX]
    rec_tx = t["/can/tx"]
    j = 0
    lag = []
    for lt, f in rec_tx:
        confirmed = f.kernel_timestamp_ns != 0
        if j < len(w_tx) and key_rec(f) == key_msg(w_tx[j]):
            if confirmed:
                assert abs(f.kernel_timestamp_ns * 1e-9 - w_tx[j].timestamp) <= 1e-3, (f, w_tx[j])
                lag.append(w_tx[j].timestamp - lt * 1e-9)
            else:
                assert near_outage(lt), f"sent frame on the bus but unconfirmed outside an outage: {f}"
            j += 1
        else:
            assert not confirmed, f"a frame logged as confirmed is not on the bus: {f}"
            assert near_outage(lt), f"a sent frame lost outside a bus outage: {f}"
    assert j == len(w_tx), f"the witness saw a sent frame the log lacks: {w_tx[j]}"
    if name == "clean":
        assert all(f.kernel_timestamp_ns != 0 for _, f in rec_tx), "unconfirmed frames in the clean trial"
    # The log time of a sent frame is the clock read just before the send, so never more
    # than 1 ms after the bus had it (log times are the monotonic clock mapped to the
    # wall clock at the start, which drifts by tens of µs in a 13 s guest run), and
    # usually within 1 ms before.
    lag.sort()
    assert lag[0] >= -1e-3, lag[:5]
    assert lag[len(lag) // 2] <= 1e-3, lag[len(lag) // 2]
    # Received: the recorder's frames are the witness's frames from the machine, in
    # order and the same, each with the kernel receive timestamp within 1 ms of the
    # witness's (the same skb, stamped once); frames missing are only those that came
    # while the recorder's bus was down and being re-opened.
    rec_rx = [(lt, f) for lt, f in t["/can/rx"] if not f.error]  # (errors: see the fd test)
    k0 = rec_rx[0][1].kernel_timestamp_ns * 1e-9
    k1 = rec_rx[-1][1].kernel_timestamp_ns * 1e-9
    w_rx = [m for m in w if m.arbitration_id not in RECORDER_TX and k0 - 1e-3 <= m.timestamp <= k1 + 1e-3]
    i = 0
    missed = []
    for m in w_rx:
        if i < len(rec_rx) and key_rec(rec_rx[i][1]) == key_msg(m) and abs(rec_rx[i][1].kernel_timestamp_ns * 1e-9 - m.timestamp) <= 1e-3:
            i += 1
        else:
            missed.append(m)
    assert i == len(rec_rx), f"recorded frame {i} of {len(rec_rx)} is not on the bus: {rec_rx[i][1]}"
    for m in missed:
        ns = m.timestamp * 1e9
        assert any(a - 20e6 <= ns <= b + 20e6 for a, b in spans), f"missed outside a bus outage: {m}"
    if name in ("clean", "fd"):
        assert not missed and not spans
    assert all(f.hw_timestamp_ns == 0 for _, f in rec_rx), "vcan has no hardware timestamps"
    # Each frame names the interface it was received or sent on.
    iface = "vcan1" if name == "fd" else "vcan0"
    assert {f.bus for _, f in t["/can/rx"]} == {iface} and {f.bus for _, f in rec_tx} == {iface}


def scores(path):
    return json.loads(run("score", "--json", path).stdout)


def surface_crossing(path, p_d=1.5708):
    """Seconds from the first engaged tick of the `p_d` segment to where sigma first
    crosses zero upward (the reaching phase's end), linearly interpolated between ticks."""
    ticks = [p for _, p in topics(path)["/controller/tick"] if p.enabled and abs(p.p_d - p_d) < 1e-3]
    assert ticks, f"no engaged tick at p_d = {p_d} in {path}"
    for a, b in zip(ticks, ticks[1:]):
        if math.isfinite(a.sigma) and math.isfinite(b.sigma) and a.sigma < 0 <= b.sigma:
            return a.t + (b.t - a.t) * a.sigma / (a.sigma - b.sigma) - ticks[0].t
    raise AssertionError(f"sigma never crosses the surface in {path}")


def test_clean_trial_scores_agree_with_the_simulation(guest, tmp_path):
    log = the_log(guest, "clean")
    seg = next(s for s in scores(log) if abs(s["p_d"] - 1.5708) < 1e-3)
    ref_log = tmp_path / "sim.mcap"
    run("sim", "--td-hat", "0.3", "--out", ref_log)
    ref = scores(ref_log)[0]
    tol = SCORE_TOLERANCE
    assert seg["sigma_rms"] <= tol["sigma_rms"] * ref["sigma_rms"], (seg, ref)
    assert seg["u_tv"] <= tol["u_tv"] * ref["u_tv"], (seg, ref)
    crossing, ref_crossing = surface_crossing(log), surface_crossing(ref_log)
    assert abs(crossing - ref_crossing) <= tol["t_cross_s"], (crossing, ref_crossing)
    assert seg["t_reach"] is not None
    assert seg["final_error"] <= tol["final_error_rad"], (seg, ref)
    assert seg["t_sliding"] is not None
    # The controller in the guest computed what this host computes from the same inputs.
    r = run("replay", "check", log, check=False)
    assert r.returncode == 0, r.stdout + r.stderr


def spool_commands(t):
    """(log time, u, enable) of every spool command sent (SpoolCommand: u int16 LE at
    1/32767, enable bit 0 of byte 2)."""
    out = []
    for lt, f in t["/can/tx"]:
        if f.id == SPOOL:
            raw = int.from_bytes(bytes(f.data[0:2]), "little", signed=True)
            out.append((lt, raw / 32767.0, bool(f.data[2] & 1)))
    return out


def test_each_fault_closes_the_valve_on_its_tick_and_latches(guest):
    t = topics(the_log(guest, "faults"))
    faults = [(lt, f) for lt, f in t["/fault"] if f.latched]
    crc = [x for x in faults if "CRC" in x[1].cause]
    stale = [x for x in faults if "stale gyro" in x[1].cause]
    bus = [x for x in faults if x[1].code in (1 << 7, 1 << 9)]
    assert crc and stale and bus, [f.cause for _, f in faults]
    ticks = {p.tick: (lt, p) for lt, p in t["/controller/tick"]}
    engages = [lt for lt, e in t["/operator/event"] if e.what == "engage"]
    cmds = spool_commands(t)
    for lt, f in [crc[0], stale[0], bus[0]]:
        tlt, tick = ticks[f.tick]
        assert tick.u == 0.0 and tick.overridden, (f.cause, tick)
        # The command of that tick (the first sent at or after it), and every one until
        # the operator's next engage: u = 0 with the enable bit clear.
        until = min((e for e in engages if e > tlt), default=float("inf"))
        held = [c for c in cmds if tlt <= c[0] < until]
        assert held, f.cause
        assert all(u == 0.0 and not en for _, u, en in held), (f.cause, held[:5])
        assert all(p.u == 0.0 for lt2, p in t["/controller/tick"] if tlt <= lt2 < until), f.cause
    # Engaged again after each fault, by the operator's edge, and commanding again.
    assert any(e > crc[0][0] for e in engages) and any(c[2] and c[0] > engages[-1] for c in cmds)


def test_the_interface_loss_was_survived_and_the_file_is_valid(guest):
    t = topics(the_log(guest, "faults"))
    notes = [f.cause for _, f in t["/fault"] if not f.latched]
    assert any("re-opened" in n and "disarmed" in n for n in notes), notes
    out = (guest / "faults.record.out").read_text()
    assert "the bus failed" in out, out
    # It went on ticking through the outage and after it.
    # (busybox's date: whole seconds)
    down = float((guest / "faults.down_at").read_text()) * 1e9
    up = (float((guest / "faults.up_at").read_text()) + 1) * 1e9
    lts = [lt for lt, _ in t["/controller/tick"]]
    assert any(down <= lt <= up for lt in lts) and lts[-1] > up + 1e9
    # The file reads strictly (every chunk CRC, index) and replays.
    assert run("replay", "check", the_log(guest, "faults"), check=False).returncode == 0
    # The machine outlived the interface loss too.
    assert rc(guest, "faults.machine") in (0, 143), (guest / "faults.machine.err").read_text()
    assert "bus error" in (guest / "faults.machine.err").read_text()


def test_fd_frames_and_an_error_frame_on_the_fd_interface(guest):
    """The fd trial: machine and recorder on vcan1 (MTU 72), a third node sending CAN FD
    frames (12, 16, 64 and 4 bytes; BRS, ESI; standard and extended) and then an error
    frame (class CAN_ERR_CRTL), as `fd_node` in guest-trial.sh sends them."""
    assert rc(guest, "fd.third") == 0, (guest / "fd.third.out").read_text()
    t = topics(the_log(guest, "fd"))
    fd = [f for _, f in t["/can/rx"] if f.fd]
    assert [(f.id, f.extended, bytes(f.data), f.brs, f.esi) for f in fd] == [
        (0x321, False, bytes.fromhex("112233445566778899AABBCC"), False, False),
        (0x322, False, bytes.fromhex("00112233445566778899AABBCCDDEEFF"), True, False),
        (0x1234_5678, True, bytes(range(64)), True, True),
        (0x323, False, bytes.fromhex("DEADBEEF"), False, True),
    ], fd
    # The error frame: logged as received, with its class and data and the kernel's
    # stamp (the witness's), and a latched bus fault: the valve closed on that tick.
    errors = [(lt, f) for lt, f in t["/can/rx"] if f.error]
    (w_ts, w_class, w_data), = error_lines(guest, "fd")
    assert len(errors) == 1, errors
    lt, e = errors[0]
    assert (e.id, bytes(e.data)) == (w_class, w_data) == (0x4, bytes.fromhex("0004000000000000"))
    assert abs(e.kernel_timestamp_ns * 1e-9 - w_ts) <= 1e-3
    faults = [(flt, f) for flt, f in t["/fault"] if f.latched and "error frame" in f.cause]
    assert faults and "0x4" in faults[0][1].cause, [f.cause for _, f in t["/fault"]]
    ticks = {p.tick: p for _, p in t["/controller/tick"]}
    assert ticks[faults[0][1].tick].u == 0.0 and ticks[faults[0][1].tick].overridden
    # Engaged and commanding before it (the trial ran on the FD interface).
    assert any(c[2] and c[0] < faults[0][0] for c in spool_commands(t))


def test_an_interface_deleted_and_created_again_is_opened_again(guest):
    """The relink trial: vcan2 deleted and created again 2 s after the recorder started
    (a USB adapter replugged). Both the recorder and the machine open it again, so the
    gyro comes back to the recorder and the recorder's commands to the machine."""
    assert rc(guest, "relink.record") == 0, (guest / "relink.record.err").read_text()
    t = topics(the_log(guest, "relink"))
    up = (float((guest / "relink.up_at").read_text()) + 1) * 1e9
    gyro_after = [lt for lt, f in t["/can/rx"] if f.id == 0x120 and lt > up]
    assert len(gyro_after) > 100, "the machine's gyro did not come back"
    assert any("re-opened" in f.cause for _, f in t["/fault"]), [f.cause for _, f in t["/fault"]]
    err = (guest / "relink.machine.err").read_text()
    assert "opened again" in err, err
    assert run("replay", "check", the_log(guest, "relink"), check=False).returncode == 0


def test_the_recorders_socketcan_test_passes_on_an_fd_interface(guest):
    links = (guest / "links.txt").read_text()
    assert "vcan0: <NOARP,UP,LOWER_UP> mtu 16 " in links, links
    assert "vcan1: <NOARP,UP,LOWER_UP> mtu 72 " in links, links
    assert rc(guest, "vcan-test") == 0, (guest / "vcan-test.out").read_text()
    assert "5 passed" in (guest / "vcan-test.out").read_text()
