"""Live pedals: the protocol over loopback, hostile input, timeout, interruption, pacing."""

import json
import logging
import math
import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from hsc_cosim.cli import main
from hsc_cosim.lab import pedal_link
from hsc_cosim.lab.pedal_emulator import make_profile, run_emulator
from hsc_cosim.lab.pedal_link import UdpPedalLink, axis_fraction
from hsc_cosim.lab.wire import DatagramError, encode_command, parse_address, parse_pedal
from hsc_cosim.models.haptic_pedal import haptic_stiffness
from hsc_cosim.storage.rundir import read_table, verify_run
from tests.conftest import RING_YAML

K, TRAVEL = 100.0, 0.30  # the default pedal


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def datagram(**fields) -> bytes:
    msg = {"v": 1, "seq": 1, "t_s": 0.0, "accelerator": 0.2, "brake": 0.0} | fields
    return json.dumps(msg).encode()


def test_parse_valid_clipped_and_dropped():
    inp = parse_pedal(datagram(accelerator_force_n=12.5))
    assert (inp.accelerator, inp.brake, inp.accelerator_force_n) == (0.2, 0.0, 12.5)
    assert math.isnan(inp.brake_force_n) and not inp.clipped
    clipped = parse_pedal(datagram(accelerator=1.7, brake=-0.2))
    assert (clipped.accelerator, clipped.brake, clipped.clipped) == (1.0, 0.0, True)
    bad = [
        (b"\xff\xfe", "malformed"),
        (b"not json", "malformed"),
        (b"[1, 2]", "malformed"),
        (datagram(v=2), "version"),
        (b'{"seq": 1, "t_s": 0, "accelerator": 0, "brake": 0}', "version"),
        (datagram(seq="1"), "malformed"),
        (datagram(seq=True), "malformed"),
        (datagram(accelerator="0.5"), "malformed"),
        (datagram(brake=None), "malformed"),
        (b'{"v": 1, "seq": 1, "t_s": 0, "accelerator": NaN, "brake": 0}', "malformed"),
        (datagram(pad="x" * 2000), "malformed"),
    ]
    for data, kind in bad:
        with pytest.raises(DatagramError) as err:
            parse_pedal(data)
        assert err.value.kind == kind, data


def test_command_encoding_and_addresses():
    cmd = json.loads(encode_command(3, 1.5, 93.0, math.nan, 4.2, 7.0, math.nan, True))
    assert cmd == {
        "v": 1,
        "seq": 3,
        "t_sim_s": 1.5,
        "accelerator_stiffness": 93.0,
        "accelerator_target": None,
        "speed_mps": 4.2,
        "gap_m": 7.0,
        "v_cmd_mps": None,
        "failure": True,
        "automation": False,
    }
    assert parse_address("127.0.0.1:5005") == ("127.0.0.1", 5005)
    for bad in ("5005", "host:", "host:99999", ":1"):
        with pytest.raises(ValueError):
            parse_address(bad)
    with pytest.raises(ValueError, match="allow-remote"):
        UdpPedalLink(("0.0.0.0", 0))


def test_hostile_datagrams_are_counted_and_only_the_peer_is_heard():
    link = UdpPedalLink(("127.0.0.1", 0))
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for data in (b"garbage", datagram(v=9), b"\x00" * 3000):
            peer.sendto(data, link.address)
        peer.sendto(datagram(accelerator=0.4), link.address)  # the first valid: the peer
        peer.sendto(datagram(accelerator=5.0, seq=2), link.address)  # clipped
        other.sendto(datagram(accelerator=0.9, seq=3), link.address)  # another host
        deadline = time.perf_counter() + 2.0
        while link.stats.received < 6 and time.perf_counter() < deadline:
            link.wait_until(time.perf_counter() + 0.01)
        s = link.stats
        assert (s.received, s.malformed, s.version, s.accepted, s.clipped, s.foreign_peer) == (
            6,
            2,
            1,
            2,
            1,
            1,
        )
        assert link.latest.accelerator == 1.0 and link.latest.seq == 2
        assert link.peer[1] == peer.getsockname()[1]
    finally:
        peer.close()
        other.close()
        link.close()


HUGE = "9" * 400  # an integer no float can hold


def drain(link: UdpPedalLink, received: int, timeout_s: float = 5.0) -> None:
    """Poll until the link has received ``received`` datagrams in all."""
    deadline = time.perf_counter() + timeout_s
    while link.stats.received < received and time.perf_counter() < deadline:
        link.poll()
    assert link.stats.received == received


def test_numbers_that_no_float_holds_are_malformed():
    """A 400-digit integer in any numeric field, or an out-of-range seq, is dropped."""
    base = {"v": 1, "seq": 1, "t_s": 0, "accelerator": 0, "brake": 0}
    for key in ("seq", "t_s", "accelerator", "brake", "accelerator_force_n", "brake_force_n"):
        text = json.dumps(base | {key: 0}).replace(f'"{key}": 0', f'"{key}": {HUGE}')
        with pytest.raises(DatagramError) as err:
            parse_pedal(text.encode())
        assert err.value.kind == "malformed", key
    for seq in (-1, 2**63, 10**30):
        with pytest.raises(DatagramError) as err:
            parse_pedal(datagram(seq=seq))
        assert err.value.kind == "malformed", seq
    with pytest.raises(DatagramError, match="finite"):
        parse_pedal(b'{"v": 1, "seq": 1, "t_s": 1e400, "accelerator": 0, "brake": 0}')
    assert parse_pedal(datagram(seq=2**63 - 1)).seq == 2**63 - 1
    assert parse_pedal(datagram(seq=0, accelerator=1)).accelerator == 1.0


def test_poll_survives_overflow_and_unexpected_errors(monkeypatch):
    """Neither an overflow, a JSON nested too deep nor a bug in parsing ends the session."""
    with pytest.raises(DatagramError, match="JSON"):
        parse_pedal(b"[" * 1024)  # a RecursionError in json
    link = UdpPedalLink(("127.0.0.1", 0))
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        huge = f'{{"v":1,"seq":1,"t_s":0,"accelerator":{HUGE},"brake":0}}'.encode()
        peer.sendto(huge, link.address)
        peer.sendto(b"[" * 1024, link.address)
        drain(link, 2)
        assert (link.stats.malformed, link.stats.accepted, link.latest) == (2, 0, None)

        def broken(data: bytes):
            raise RuntimeError("a bug")

        monkeypatch.setattr(pedal_link, "parse_pedal", broken)
        peer.sendto(datagram(), link.address)
        drain(link, 3)
        assert (link.stats.malformed, link.stats.accepted, link.latest) == (3, 0, None)
    finally:
        peer.close()
        link.close()


def test_version_must_be_the_integer_one():
    for v in (True, 1.0, "1"):
        with pytest.raises(DatagramError) as err:
            parse_pedal(datagram(v=v))
        assert err.value.kind == "version", v


def test_replayed_and_duplicated_seq_are_stale():
    """An older or repeated seq from the peer never overrides a newer one."""
    link = UdpPedalLink(("127.0.0.1", 0))
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sent = [(5, 0.5), (3, 0.9), (5, 0.8), (6, 0.6), (4, 0.9), (0, 0.9)]
        for seq, acc in sent:
            peer.sendto(datagram(seq=seq, accelerator=acc), link.address)
            drain(link, link.stats.received + 1)  # one poll per datagram: each replay is read
        assert (link.latest.seq, link.latest.accelerator) == (6, 0.6)
        assert (link.stats.accepted, link.stats.stale) == (2, 4)
    finally:
        peer.close()
        link.close()


def flood_socket(link: UdpPedalLink) -> socket.socket:
    """A peer socket, and room in the link's receive buffer for a few thousand datagrams."""
    link.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    return socket.socket(socket.AF_INET, socket.SOCK_DGRAM)


def test_one_poll_reads_a_bounded_number_of_datagrams():
    link = UdpPedalLink(("127.0.0.1", 0))
    peer = flood_socket(link)
    try:
        for _ in range(5000):
            peer.sendto(b"garbage", link.address)
        select.select([link.sock], [], [], 5.0)
        link.poll()
        assert link.stats.received == pedal_link.MAX_DATAGRAMS_PER_POLL
        link.poll()  # more were waiting: the next poll reads the next batch
        assert link.stats.received == 2 * pedal_link.MAX_DATAGRAMS_PER_POLL
    finally:
        peer.close()
        link.close()


def test_dropped_datagrams_are_logged_at_a_limited_rate(caplog, monkeypatch):
    """2000 drops give a few log lines, and the suppressed ones are counted in a summary."""
    caplog.set_level(logging.DEBUG, logger="hsc_cosim.lab.live")
    link = UdpPedalLink(("127.0.0.1", 0))
    peer = flood_socket(link)
    try:
        for _ in range(20):
            for _ in range(100):
                peer.sendto(b"garbage", link.address)
            drain(link, link.stats.received + 100)
        assert link.stats.malformed == 2000
        records = [r for r in caplog.records if r.name == "hsc_cosim.lab.live"]
        assert 1 <= len(records) <= 10
        monkeypatch.setattr(pedal_link, "DROP_LOG_INTERVAL_S", 0.01)
        time.sleep(0.02)
        link.poll()  # nothing waiting: the summary of the suppressed drops is due
        messages = [r.getMessage() for r in caplog.records if r.name == "hsc_cosim.lab.live"]
        shown = sum("datagram dropped" in m for m in messages)
        more = sum(int(n) for m in messages for n in re.findall(r"(\d+) more", m))
        assert shown + more == 2000, messages
    finally:
        peer.close()
        link.close()


FLOOD = """
import socket, sys, time
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
target, end = ("127.0.0.1", int(sys.argv[1])), time.perf_counter() + float(sys.argv[2])
while time.perf_counter() < end:
    try:
        sock.sendto(b"garbage", target)
    except OSError:
        pass
"""


def test_wait_until_keeps_its_deadline_under_a_flood():
    link = UdpPedalLink(("127.0.0.1", 0))
    flood = subprocess.Popen([sys.executable, "-c", FLOOD, str(link.address[1]), "3"])
    try:
        assert select.select([link.sock], [], [], 10.0)[0], "the flood never came"
        overrun_s = []
        for _ in range(10):
            deadline = time.perf_counter() + 0.02
            link.wait_until(deadline)
            overrun_s.append(time.perf_counter() - deadline)
        assert flood.poll() is None, "the flood ended before the measurement"
        assert 0.0 <= min(overrun_s) and max(overrun_s) < 0.1, overrun_s  # generous: shared CPUs
        assert link.stats.malformed > 10 * pedal_link.MAX_DATAGRAMS_PER_POLL
    finally:
        flood.kill()
        flood.wait()
        link.close()


PEDAL_THEN_FLOOD = """
import json, socket, sys, time
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.bind(("127.0.0.1", 0))
sock.setblocking(False)
target, seq, t_sim_s = ("127.0.0.1", int(sys.argv[1])), 0, 0.0
give_up = time.perf_counter() + 60.0
while t_sim_s < 0.5 and time.perf_counter() < give_up:  # a pedal up to 0.5 s simulated
    msg = {"v": 1, "seq": seq, "t_s": 0.01 * seq, "accelerator": 0.3, "brake": 0.0}
    seq += 1
    try:
        sock.sendto(json.dumps(msg).encode(), target)
        while True:
            t_sim_s = json.loads(sock.recv(4096))["t_sim_s"]
    except OSError:
        pass
    time.sleep(0.01)
end = time.perf_counter() + 2.0  # then it stops and floods garbage from its address
while time.perf_counter() < end:
    try:
        sock.sendto(b"garbage", target)
    except OSError:
        pass
"""


@pytest.mark.sumo
def test_a_flooding_peer_still_gets_the_safe_state(tmp_path):
    """Garbage as fast as the peer can send: the timeout fires, pacing holds, and once
    the pedal has been gone for more than a second the drive ends as ``pedal_lost``."""
    # the chain compiles on its first use (numba caches it): not inside the paced loop
    warm_up = [
        "run",
        str(RING_YAML),
        "--condition",
        "manual",
        "--duration",
        "0.2",
        "--out",
        str(tmp_path / "warm-up"),
    ]
    assert main(warm_up) == 0
    port = free_port()
    pedal = subprocess.Popen([sys.executable, "-c", PEDAL_THEN_FLOOD, str(port)])
    out = tmp_path / "flood"
    args = [
        "live",
        str(RING_YAML),
        "--condition",
        "manual",
        "--listen",
        f"127.0.0.1:{port}",
        "--duration",
        "3",
        "--out",
        str(out),
    ]
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        rc = main(args)
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)
        pedal.kill()
        pedal.wait()
    assert rc == 1  # the pedal was lost: an incomplete drive
    run = json.loads((out / "run.json").read_text())
    info = run["live"]
    assert run["ended_by"] == "pedal_lost" and verify_run(out)[1] is not None
    assert info["link"]["malformed"] > 1000 and info["link"]["accepted"] > 10, info["link"]
    assert info["pedal_timeouts"]["count"] >= 1 and info["pedal_timeouts"]["lost"]
    assert 1.0 < info["pedal_timeouts"]["lost_s"] < 1.3  # ended at once past the limit
    assert info["pacing"]["lateness_max_s"] < 0.3, info["pacing"]  # ~5 ms; was > 0.7 s


def test_axis_fraction_and_profiles(tmp_path):
    assert axis_fraction(-1.0) == 0.0 and axis_fraction(1.0) == 1.0
    assert axis_fraction(0.0) == 0.5 and axis_fraction(1.0, invert=True) == 0.0
    assert axis_fraction(-0.99) == 0.0  # inside the dead zone
    assert make_profile("constant:0.3,0.1")(5.0) == (0.3, 0.1)
    assert make_profile("drive")(24.0) == (0.0, 0.3)
    for bad in ("constant:x", "constant:2", "wobble", f"trace:{tmp_path / 'none.csv'}"):
        with pytest.raises(ValueError):
            make_profile(bad)


def live_session(tmp_path, condition, profile, duration_s=3.0, pause=None, scenario=RING_YAML):
    """Run ``hsc-cosim live`` in this process against an emulator thread."""
    port = free_port()
    commands: list[dict] = []
    done = threading.Event()
    emu_args = (
        ("127.0.0.1", port),
        make_profile(profile),
        100.0,
        duration_s + 10.0,
        pause,
        commands.append,
        done.is_set,
    )
    emu = threading.Thread(target=run_emulator, args=emu_args, daemon=True)
    emu.start()
    out = tmp_path / condition
    args = [
        "live",
        str(scenario),
        "--condition",
        condition,
        "--listen",
        f"127.0.0.1:{port}",
        "--duration",
        str(duration_s),
        "--out",
        str(out),
    ]
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        rc = main(args)
    finally:
        done.set()
        emu.join(5.0)
        for sig, handler in before.items():
            signal.signal(sig, handler)
    assert rc == 0
    return out, commands, json.loads((out / "run.json").read_text())


@pytest.mark.sumo
def test_haptic_session_end_to_end(tmp_path):
    trace = tmp_path / "ramp.csv"
    trace.write_text("t_s,accelerator,brake\n0,0.05,0\n3,0.6,0\n")
    out, commands, run = live_session(tmp_path, "haptic", f"trace:{trace}")
    assert (out / "trajectories.parquet").exists() and (out / "metrics.json").exists()
    assert run["pedal_source"] == "LivePedals" and not run["interrupted"]
    live = run["live"]
    assert live["pacing"]["substeps"] == 150  # 3 s at 0.02 s, each one paced
    assert live["link"]["commands_sent"] == 150 and live["link"]["malformed"] == 0
    assert len(commands) > 100
    assert {
        "v",
        "seq",
        "t_sim_s",
        "accelerator_stiffness",
        "accelerator_target",
        "speed_mps",
        "gap_m",
        "v_cmd_mps",
        "failure",
        "automation",
    } == set(commands[0])
    assert run["driver"] == "live" and not any(c["automation"] for c in commands)
    # the stiffness is eq. 4 of the pedal position the emulator sent and the target
    checked = 0
    softer = [c for c in commands if c["accelerator_target"] == 1.0]
    k = [c["accelerator_stiffness"] for c in softer]
    assert all(x < K for x in k)  # pedal below its target: softer (K_h = 30)
    assert k[-1] > k[0]  # the ramp presses deeper: the softening shrinks
    for c in softer:
        s = K - c["accelerator_stiffness"]  # = 30 (S_t - S_p) with S_t = TRAVEL
        pedal = TRAVEL - s / 30.0
        assert 0.0 <= pedal <= 0.6 * TRAVEL + 1e-6
        expected = haptic_stiffness(pedal, TRAVEL, K)
        assert c["accelerator_stiffness"] == pytest.approx(expected)
        checked += 1
    assert checked > 50
    ego = read_table(out, "ego")
    assert ego["accelerator"].iloc[-1] > ego["accelerator"].iloc[0]  # the recorded ramp


@pytest.mark.sumo
def test_release_side_stiffens(tmp_path):
    """Pressing while the controller wants the pedal released: the pedal stiffens."""
    uniform = tmp_path / "uniform.yaml"  # the ego starts 7.6 m behind its leader
    text = RING_YAML.read_text().replace("placement: bunched", "placement: uniform")
    uniform.write_text(text)
    _, commands, _ = live_session(tmp_path, "haptic", "constant:0.5", 6.0, scenario=uniform)
    stiff = [
        c for c in commands if c["accelerator_target"] is not None and c["accelerator_target"] < 0.5
    ]
    assert stiff, "the controller never asked to release"
    for c in stiff:
        expected = haptic_stiffness(0.5 * TRAVEL, c["accelerator_target"] * TRAVEL, K)
        assert c["accelerator_stiffness"] == pytest.approx(expected, rel=1e-5)
        assert c["accelerator_stiffness"] > K


@pytest.mark.sumo
def test_timeout_puts_the_ego_in_a_safe_state(tmp_path):
    out, _, run = live_session(tmp_path, "manual", "constant:0.4", 3.0, pause=(1.0, 0.7))
    timeouts = run["live"]["pedal_timeouts"]
    assert timeouts["count"] == 1 and not timeouts["lost"]  # 0.7 s: below the 1 s limit
    assert run["ended_by"] == "duration"
    event = timeouts["events"][0]
    # the emulator's clock runs ahead of the session's by SUMO's start-up: check durations
    assert 0.0 < event["t_sim_s"] < 2.5
    assert 0.3 < event["end_t_sim_s"] - event["t_sim_s"] < 0.7  # 0.7 s pause minus the 0.2 s
    assert 0.6 < event["lost_s"] < 0.8 and timeouts["lost_s"] == event["lost_s"]
    ego = read_table(out, "ego")
    # a row at t holds the pedals of its step's last sub-step (t + 0.08 s)
    t0, t1 = event["t_sim_s"], event["end_t_sim_s"]
    during = ego[(ego.t_s >= t0) & (ego.t_s + 0.1 < t1 - 1e-9)]
    assert (during["accelerator"] == 0.0).all()
    assert during["brake"].is_monotonic_increasing and during["brake"].iloc[-1] > 0.1
    after = ego[ego.t_s > t1 + 0.2]
    assert (after["accelerator"] == 0.4).all() and (after["brake"] == 0.0).all()


@pytest.mark.sumo
def test_automated_live_intervention(tmp_path):
    """The automation drives until the driver presses the brake."""
    trace = tmp_path / "late-brake.csv"
    trace.write_text("t_s,accelerator,brake\n0,0,0\n2.0,0,0\n2.01,0,0.3\n4,0,0.3\n")
    out, _, run = live_session(tmp_path, "automated", f"trace:{trace}")
    t_int = run["live"]["intervention_t_s"]
    assert 0.5 < t_int < 2.5  # the emulator's clock runs ahead by SUMO's start-up
    ego = read_table(out, "ego")
    assert ego[ego.t_s < t_int - 0.1]["accelerator"].max() > 0.3  # the automation pressed
    assert (ego[ego.t_s > t_int + 0.5]["brake"] > 0.25).all()


@pytest.mark.sumo
def test_sigterm_ends_with_everything_written(tmp_path):
    port = free_port()
    done = threading.Event()
    emu = threading.Thread(
        target=run_emulator,
        daemon=True,
        args=(
            ("127.0.0.1", port),
            make_profile("constant:0.2"),
            100.0,
            60.0,
            None,
            None,
            done.is_set,
        ),
    )
    emu.start()
    out = tmp_path / "interrupted"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hsc_cosim.cli",
            "live",
            str(RING_YAML),
            "--condition",
            "manual",
            "--listen",
            f"127.0.0.1:{port}",
            "--duration",
            "60",
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.time() + 60
        while time.time() < deadline and "driving" not in proc.stdout.readline():
            pass
        time.sleep(2.0)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        done.set()
        proc.kill()
    assert proc.returncode == 130, stderr  # interrupted, everything written
    assert "interrupted" in stdout
    run = json.loads((out / "run.json").read_text())
    assert run["interrupted"] and run["ended_by"] == "interrupted"
    assert 0.5 < run["end_time_s"] < 30.0
    assert len(read_table(out, "ego")) == run["steps"]


def test_live_bad_input(capsys, monkeypatch):
    args = ["live", str(RING_YAML), "--condition", "manual"]
    assert main([*args, "--listen", "0.0.0.0:5999"]) == 2
    assert main([*args, "--listen", "nonsense"]) == 2
    assert main([*args, "--pedal", "joystick"]) == 2  # no game controller on this machine
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main([*args, "--gui"]) == 2  # checked before sumo-gui could kill the process
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and "allow-remote" in err[0]
    assert "pygame" in err[2] or "game controller" in err[2]
    assert "display" in err[3]


def test_emulator_bad_input(capsys):
    for bad in ("constant:", "constant:0.1,0.2,0.3"):
        with pytest.raises(ValueError, match="one or two numbers"):
            make_profile(bad)
    for args in (
        ["--pause", "nan:1"],
        ["--pause", "0:inf"],
        ["--pause", "1:-1"],
        ["--target", "nonexistent.invalid:5005"],
        ["--profile", "constant:"],
    ):
        assert main(["pedal-emulator", *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("hsc-cosim: error:"), err
