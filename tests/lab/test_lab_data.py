"""Human data that can be trusted: a lab's drives and answers are never faked, lost or
mixed. Real SUMO, real processes, the real wire protocols."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas as pd
import pytest

from hsc_cosim.cli import main
from hsc_cosim.lab import questionnaire as acceptance
from hsc_cosim.lab.experiment import ProtocolError, latin_square, read_protocol
from hsc_cosim.lab.pedal_calibration import PedalCalibration
from hsc_cosim.lab.pedal_emulator import LabProfile, make_profile, run_emulator
from hsc_cosim.lab.view import dial_kmh
from hsc_cosim.lab.wire import encode_pedal, encode_scene
from hsc_cosim.scenario.load import load_scenario
from hsc_cosim.studies.human import add_participant
from hsc_cosim.studies.plan import Session, StudyError, check_session
from tests.conftest import RING_YAML
from tests.lab.test_live import free_port

SHORT = [
    "--duration",
    "6",
    "--set",
    "failure.time_s=3",
    "--set",
    "failure.observe_s=1",
    "--set",
    "failure.max_after_s=2",
    "--set",
    "failure.end_after_reaction_s=1",
]
CLI = [sys.executable, "-m", "hsc_cosim.cli"]
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def cli(*args: str, stdin: str = "", timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*CLI, *args], input=stdin, capture_output=True, text=True, timeout=timeout, env=ENV
    )


def experiment(study: Path, k: int, port: int, stdin: str, *extra: str):
    return cli(
        "experiment",
        str(RING_YAML),
        "--participant",
        str(k),
        "--out",
        str(study),
        "--listen",
        f"127.0.0.1:{port}",
        "--practice",
        "2",
        *SHORT,
        *extra,
        stdin=stdin,
    )


class ScriptedPedal(threading.Thread):
    """A pedal bridge for a whole protocol: the ``lab`` profile at 100 Hz; drives are
    counted by the commands' seq starting again. In drive ``n`` a silence of
    ``silence[n] = (at_t_sim_s, seconds)``; between drives (no command for 0.05 s), before
    each drive in ``new_port``, the bridge restarts (a new socket, seq from 0)."""

    def __init__(
        self,
        port: int,
        silence: dict[int, tuple[float, float]] | None = None,
        new_port: tuple[int, ...] = (),
    ) -> None:
        super().__init__(daemon=True)
        self.target, self.silence, self.new_port = ("127.0.0.1", port), silence or {}, new_port
        self.done = threading.Event()
        self.profile = LabProfile()
        self.drive, self.t_sim_s, self.quiet_until, self.seq = 0, -1.0, 0.0, -1
        self.ports: list[int] = []

    def _socket(self) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
        self.ports.append(sock.getsockname()[1])
        return sock

    def run(self) -> None:
        sock, seq, t0 = self._socket(), 0, time.perf_counter()
        heard, between = None, False
        while not self.done.is_set():
            now = time.perf_counter()
            if heard is not None and not between and now - heard > 0.05:  # a drive ended
                between = True
                if self.drive + 1 in self.new_port:
                    sock.close()
                    sock, seq = self._socket(), 0
            if now >= self.quiet_until:
                acc, brk = self.profile(now - t0)
                try:
                    sock.sendto(encode_pedal(seq, now - t0, acc, brk), self.target)
                except OSError:
                    pass
                seq += 1
            while True:
                try:
                    cmd = json.loads(sock.recv(65536))
                except (BlockingIOError, OSError):
                    break
                heard, between = time.perf_counter(), False
                if cmd["seq"] <= self.seq or self.drive == 0:  # the next drive's first
                    self.drive, self.t_sim_s = self.drive + 1, -1.0
                self.seq = cmd["seq"]
                at, length = self.silence.get(self.drive, (None, 0.0))
                if at is not None and self.t_sim_s < at <= cmd["t_sim_s"]:
                    self.quiet_until = time.perf_counter() + length
                self.t_sim_s = cmd["t_sim_s"]
                self.profile.observe(cmd, time.perf_counter() - t0)
            time.sleep(0.01)
        sock.close()


def protocol_input(k: int, extra_after: int | None = None) -> str:
    """The operator's Enter before each drive and the participant's answers, in the
    order of participant ``k``; ``extra_after``: one more Enter after that drive (a
    void drive started again)."""
    lines, drives = [""], 1  # the practice
    for c in latin_square()[k - 1]:
        lines.append("")
        drives += 1
        if extra_after == drives:
            lines.append("")
        if c in ("haptic", "automated"):
            lines += ["1"] * 9
    return "\n".join(lines) + "\n"


@pytest.mark.sumo
def test_a_lost_pedal_voids_the_drive_which_is_driven_again(tmp_path):
    """Every drive waits for a live pedal (a restarted bridge, new port, is heard); a
    pedal lost for 2 s ends the drive at once as ``pedal_lost``, the operator sees it,
    the unfinished drive is kept aside and driven again; the link's counters are each
    drive's own; the ``lab`` profile rests while the automation drives and brakes after
    the failure, so all three conditions are rehearsed; the report counts only complete
    drives and lists the pedal timeouts."""
    study, port = tmp_path / "lab", free_port()
    pedal = ScriptedPedal(port, silence={2: (1.0, 2.0)}, new_port=(3,))
    pedal.start()
    try:
        r = experiment(study, 1, port, protocol_input(1, extra_after=2))
    finally:
        pedal.done.set()
        pedal.join(5)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out
    assert "PEDAL LOST" in out and "VOID" in out, out
    assert len(pedal.ports) == 2  # the bridge restarted from a new port between drives
    kept = study / "runs" / "01-manual.attempt1"
    void = json.loads((kept / "run.json").read_text())
    assert void["ended_by"] == "pedal_lost" and void["live"]["pedal_timeouts"]["lost"]
    assert void["live"]["pedal_timeouts"]["lost_s"] < 1.3  # ended as soon as it was lost
    for name in ("01-practice", "01-manual", "01-haptic", "01-automated"):
        run = json.loads((study / "runs" / name / "run.json").read_text())
        assert run["driver"] == "live" and run["ended_by"] in ("duration", "takeover"), name
        link, substeps = run["live"]["link"], run["live"]["pacing"]["substeps"]
        assert link["commands_sent"] == substeps, (name, link)  # per drive, not summed
        assert link["foreign_peer"] == 0 and not run["live"]["pedal_timeouts"]["lost"]
    automated = json.loads((study / "runs" / "01-automated" / "run.json").read_text())
    assert automated["live"]["intervention_t_s"] >= 3.0  # rested until the failure at 3 s
    assert main(["analyze", str(study)]) == 0
    metrics = pd.read_csv(study / "metrics.csv")
    assert len(metrics) == 3 and (metrics["status"] == "ok").all()  # the void drive is not one
    report = (study / "report.md").read_text()
    assert "Human participants" in report and "**Pedal link**" in report
    assert "hsc-cosim experiment" in report.split("**Command**")[1].splitlines()[0]
    assert "people's drives cannot be rerun" in report
    assert "`failure.time_s=3`" in report  # the experiment's overrides are the study's
    # a participant added later: the old report is removed (it no longer covers everyone)
    scn = load_scenario(RING_YAML, *_overrides())
    add_participant(study, scn, 2, ("manual", "haptic", "automated"), [])
    assert not (study / "report.md").exists() and not (study / "metrics.csv").exists()


def _overrides():
    from hsc_cosim.scenario.load import parse_set

    return [parse_set("duration_s=6"), *(parse_set(v) for v in SHORT[3::2])]


@pytest.mark.sumo
def test_no_pedal_before_a_later_drive_stops_the_protocol(tmp_path):
    """A bridge that is gone when the operator starts the next drive: the experiment
    waits ``--wait`` for it and stops (exit 1), the finished drive kept, nothing faked."""
    study, port = tmp_path / "lab", free_port()
    done, t = _emulator_thread(port, "constant:0.2", stop_after_s=None)
    try:
        first = experiment(study, 1, port, "\n", "--wait", "5")  # the practice only
    finally:
        done.set()
        t.join(5)
    assert first.returncode == 1 and "no more input" in first.stdout, first.stdout + first.stderr
    r = experiment(study, 1, port, "\n\n", "--wait", "1")  # no bridge any more
    assert r.returncode == 1 and "no pedal datagram within 1 s" in r.stderr, r.stderr
    assert not (study / "runs" / "01-manual").exists()
    assert "practice drive: done" in r.stdout


def _emulator_thread(port, profile, stop_after_s=None):
    done = threading.Event()
    t = threading.Thread(
        target=run_emulator,
        daemon=True,
        kwargs={
            "target": ("127.0.0.1", port),
            "profile": make_profile(profile),
            "rate_hz": 100.0,
            "duration_s": stop_after_s or 600.0,
            "stop": done.is_set,
        },
    )
    t.start()
    return done, t


def _synthetic_study(tmp_path) -> Path:
    out = tmp_path / "synthetic"
    assert (
        main(
            [
                "study",
                str(RING_YAML),
                "--participants",
                "1",
                "--conditions",
                "manual",
                "--duration",
                "5",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    return out


@pytest.mark.sumo
def test_human_and_synthetic_studies_never_take_each_others_runs(tmp_path, capsys):
    synthetic = _synthetic_study(tmp_path)
    before = sorted(p.name for p in synthetic.rglob("*"))
    # 1. an experiment into a synthetic study is refused, nothing written
    assert (
        main(
            [
                "experiment",
                str(RING_YAML),
                "--participant",
                "1",
                "--out",
                str(synthetic),
                "--duration",
                "5",
            ]
        )
        == 2
    )
    assert "a synthetic study" in capsys.readouterr().err
    assert sorted(p.name for p in synthetic.rglob("*")) == before
    # 2. a human study: study --resume / --force never write into it
    human = tmp_path / "human"
    scn = load_scenario(RING_YAML)
    add_participant(human, scn.model_copy(update={"duration_s": 5.0}), 1, ("manual",))
    (human / "protocol.json").write_text('{"version": 1, "participants": {}}')
    for flag in ("--resume", "--force"):
        assert (
            main(
                [
                    "study",
                    str(RING_YAML),
                    "--participants",
                    "1",
                    "--duration",
                    "5",
                    "--conditions",
                    "manual",
                    "--out",
                    str(human),
                    flag,
                ]
            )
            == 2
        )
        assert "a human study" in capsys.readouterr().err
    assert not (human / "runs").exists()
    # a synthetic run copied into the human study is not its session (nor the reverse)
    (human / "runs").mkdir()
    shutil.copytree(synthetic / "runs" / "01-manual", human / "runs" / "01-manual")
    plan = json.loads((human / "study.json").read_text())
    reason = check_session(human, plan, Session(1, "manual"))[1]
    assert reason is not None and "driven by synthetic, not a human study's run" in reason
    # 3. anything else as --out: a run, a user's notes, a validation directory
    run = tmp_path / "run"
    assert (
        main(["run", str(RING_YAML), "--condition", "manual", "--duration", "2", "--out", str(run)])
        == 0
    )
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "notes.txt").write_text("mine")
    pops = tmp_path / "pops"
    pops.mkdir()
    (pops / "populations.json").write_text('{"seeds": [1]}')
    capsys.readouterr()
    for bad in (run, notes, pops):
        listing = sorted(p.name for p in bad.rglob("*"))
        assert main(["experiment", str(RING_YAML), "--participant", "1", "--out", str(bad)]) == 2
        assert sorted(p.name for p in bad.rglob("*")) == listing  # nothing written, no lock
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all("is not a study" in e for e in err), err


def test_tampered_protocol_files_are_one_line(tmp_path, capsys):
    bad = [
        '{"version":1,"participants":[]}',
        '{"version":1}',
        '{"participants":{"1":"MHA"}}',
        '{"version":1,"participants":{"1":{"how":"latin"}}}',
        '{"version":1,"participants":{"1":{"order":5}}}',
        '{"version":1,"participants":{"1":{"order":"MHA"}}}',
        '{"version":1,"participants":{"x":{"order":["manual","haptic","automated"]}}}',
        "[1]",
        "not json",
    ]
    for text in bad:
        (tmp_path / "protocol.json").write_text(text)
        with pytest.raises(ProtocolError, match=r"protocol\.json"):
            read_protocol(tmp_path)
        assert (
            main(["experiment", str(RING_YAML), "--participant", "1", "--out", str(tmp_path)]) == 2
        )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == len(bad) and all("protocol.json" in e for e in err), err
    good = '{"version":1,"participants":{"2":{"order":["haptic","manual","automated"]}}}'
    (tmp_path / "protocol.json").write_text(good)
    assert read_protocol(tmp_path) == {2: {"order": ("haptic", "manual", "automated"), "how": ""}}


def _answers(tmp_path, rows: list[str]) -> Path:
    header = ",".join(acceptance.COLUMNS)
    (tmp_path / acceptance.FILE).write_text("\n".join([header, *rows]) + "\n")
    return tmp_path


def test_answers_that_are_not_answers_are_refused(tmp_path):
    ok = "1,haptic,1,1,1,1,1,1,1,1,1,0.6,0.0"
    assert len(acceptance.read(_answers(tmp_path, [ok]), participants={1})) == 1
    for rows, why in (
        (["1,haptic,,1,1,1,1,1,1,1,1,0.6,0.0"], "not a rating"),  # an empty item
        (["1,haptic,1,1,1,1,1,1,1,1,1,,0.0"], "not an answer"),  # an empty score
        (["1,haptic,1,1,1,1,1,1,1,1,1,0.6,"], "not an answer"),
        (["99,haptic,1,1,1,1,1,1,1,1,1,0.6,0.0"], "not one of the study's"),
        (["-5,haptic,1,1,1,1,1,1,1,1,1,0.6,0.0"], "not a number"),
        (["1.7,haptic,1,1,1,1,1,1,1,1,1,0.6,0.0"], "not a number"),
        ([ok, ok], "rated haptic twice"),
        (["1,haptic,٢,1,1,1,1,1,1,1,1,0.6,0.0"], "not a rating"),
    ):
        with pytest.raises(acceptance.AnswerError, match=why) as err:
            acceptance.read(_answers(tmp_path, rows), participants={1})
        assert str(tmp_path / acceptance.FILE) in str(err.value)
        assert "\n" not in str(err.value)


def test_ratings_are_ascii_and_long_answers_are_cut():
    for text in ("٢", "２", "1.0", "--1", "2 2"):
        with pytest.raises(acceptance.AnswerError):
            acceptance.parse_rating(text)
    with pytest.raises(acceptance.AnswerError) as err:
        acceptance.parse_rating("7" * 5000)
    assert len(str(err.value)) < 100 and "5000 characters" in str(err.value)
    assert [acceptance.parse_rating(t) for t in ("+2", " -1 ", "0", "2")] == [2, -1, 0, 2]


def test_calibration_files_are_checked_strictly(tmp_path):
    good = {"accelerator_rest": 0.1, "accelerator_full": 0.9, "brake_rest": 0.0, "brake_full": 1}
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(good))
    assert PedalCalibration.load(path).accelerator_full == 0.9
    for change in (
        {"accelerator_rest": int("9" * 400)},
        {"accelerator_rest": -1e308, "accelerator_full": 1e308},
        {"brake_rest": "0.1"},
        {"brake_full": True},
        {"accelerator_full": 1.5},
        {"brake_rest": -0.2},
        {"brake_full": None},
    ):
        path.write_text(json.dumps(good | change))
        with pytest.raises(ValueError, match="not a pedal calibration") as err:
            PedalCalibration.load(path)
        assert "\n" not in str(err.value)
    path.write_text("[" * 100000)
    with pytest.raises(ValueError, match="not a pedal calibration"):
        PedalCalibration.load(path)
    with pytest.raises(ValueError):
        PedalCalibration(1.2, 0.2)


def test_pedal_check_checks_its_output_first_and_ends_on_eof(tmp_path):
    port = free_port()
    r = cli("pedal-check", "--listen", f"127.0.0.1:{port}", "--out", str(tmp_path), timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--out" in r.stderr, r.stderr
    assert "pedal on" not in r.stdout  # refused at once: it never listened for the pedal
    done, t = _emulator_thread(port, "constant:0.2")
    try:
        r = subprocess.run(
            [
                *CLI,
                "pedal-check",
                "--listen",
                f"127.0.0.1:{port}",
                "--out",
                str(tmp_path / "cal.json"),
            ],
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        done.set()
        t.join(5)
    assert r.returncode == 2 and "input ended" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "cal.json").exists()


def test_the_emulator_survives_stray_datagrams():
    """Any local process can send to the emulator's port: nothing it sends is fatal, and
    only the session's commands and one sender's scenes are taken."""
    emu_port, session_port = free_port(), free_port()
    session = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    session.bind(("127.0.0.1", session_port))
    commands: list[dict] = []
    stats = {}

    def emulate() -> None:
        stats["s"] = run_emulator(
            ("127.0.0.1", session_port),
            make_profile("lab"),
            100.0,
            2.0,
            on_command=commands.append,
            bind=("127.0.0.1", emu_port),
        )

    t = threading.Thread(target=emulate)
    t.start()
    time.sleep(0.3)
    stray = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for data in (
        b"not json",
        b"[1]",
        b'"str"',
        b'{"seq":"x"}',
        b'{"seq":null}',
        b'{"v":1,"seq":1,"t_sim_s":"x"}',
        b"\xff" * 2000,
    ):
        stray.sendto(data, ("127.0.0.1", emu_port))
        session.sendto(data, ("127.0.0.1", emu_port))  # from the session's own address too
    cmd = {"v": 1, "seq": 0, "t_sim_s": 0.5, "failure": False, "automation": True}
    stray.sendto(json.dumps(cmd).encode(), ("127.0.0.1", emu_port))  # not the session
    session.sendto(json.dumps(cmd).encode(), ("127.0.0.1", emu_port))
    poses = [[0.0, -42.0, 0.0, 5.0, 5.0]]
    scene = encode_scene(0, 0.5, ["ego"], poses, 42.0)
    stray.sendto(scene, ("127.0.0.1", emu_port))
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.sendto(encode_scene(1, 0.6, ["ego"], poses, 42.0), ("127.0.0.1", emu_port))
    t.join(10)
    s = stats["s"]
    assert len(commands) == 1 and commands[0]["automation"] is True
    assert s.scenes == 1 and s.dropped == 16 and s.sent > 150, s
    for sock in (stray, session, other):
        sock.close()


def test_the_lab_profile_follows_the_commands():
    lab = LabProfile()
    assert lab(0.0) == (0.0, 0.0)  # no command yet: at rest
    lab.observe({"t_sim_s": 0.0, "automation": True, "failure": False}, 0.0)
    assert lab(5.0) == (0.0, 0.0)  # the automation drives
    lab.observe({"t_sim_s": 3.0, "automation": True, "failure": True}, 5.0)
    lab.observe({"t_sim_s": 4.0, "automation": True, "failure": True}, 6.0)
    assert lab(6.0) == (0.0, 0.0)
    lab.observe({"t_sim_s": 4.6, "automation": True, "failure": True}, 6.55)
    assert lab(6.6) == (0.0, 0.5)  # 1.5 s after the failure: the brake
    assert lab(6.7) == (0.0, 0.0)  # no command for 0.05 s: between drives, at rest
    lab.observe({"t_sim_s": 0.0, "automation": False, "failure": False}, 20.0)  # next drive
    assert lab(20.0)[0] > 0.1 and lab(20.0)[1] == 0.0  # a manual drive: it drives


def test_small_lab_usability_items(tmp_path, capsys):
    assert dial_kmh(25) == 60 and dial_kmh(90) == 120 and dial_kmh(30, 120) == 120
    highway = RING_YAML.parent / "phantom_highway.yaml"
    assert (
        main(["experiment", str(highway), "--participant", "1", "--out", str(tmp_path / "h")]) == 2
    )
    assert "experiments run on the ring" in capsys.readouterr().err
    assert (
        main(
            [
                "experiment",
                str(RING_YAML),
                "--participant",
                "1",
                "--out",
                str(tmp_path / "x"),
                "--scene",
                "nosuchhost.invalid:5000",
            ]
        )
        == 2
    )
    assert "--scene nosuchhost.invalid:5000: unknown host" in capsys.readouterr().err
    assert main(["view", "--screenshot", "/proc/x/shot.png", "--duration", "1"]) == 2
    assert "--screenshot" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not (tmp_path / "h").exists()


def test_live_refuses_its_out_before_waiting_for_the_pedal(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    r = cli(
        "live",
        str(RING_YAML),
        "--condition",
        "manual",
        "--listen",
        f"127.0.0.1:{free_port()}",
        "--out",
        str(tmp_path),
        timeout=60,
    )
    assert r.returncode == 2 and "notes.txt" in r.stderr
    assert "waiting for the pedal" not in r.stdout  # refused before it waits


@pytest.mark.sumo
def test_short_drives_warn_that_no_failure_happens(tmp_path):
    port = free_port()
    done, t = _emulator_thread(port, "constant:0.2")
    try:
        r = cli(
            "live",
            str(RING_YAML),
            "--condition",
            "haptic",
            "--duration",
            "2",
            "--listen",
            f"127.0.0.1:{port}",
            "--out",
            str(tmp_path / "run"),
        )
    finally:
        done.set()
        t.join(5)
    assert r.returncode == 0, r.stderr
    assert "no haptic drive will meet it" in r.stderr


@pytest.mark.sumo
def test_sigterm_at_a_prompt_ends_the_experiment_with_a_message(tmp_path):
    port = free_port()
    done, t = _emulator_thread(port, "constant:0.2")
    p = subprocess.Popen(
        [
            *CLI,
            "experiment",
            str(RING_YAML),
            "--participant",
            "1",
            "--out",
            str(tmp_path / "lab"),
            "--listen",
            f"127.0.0.1:{port}",
            *SHORT,
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    try:
        seen = ""  # up to the first prompt (the practice's), written without a newline
        while "Press Enter" not in seen:
            char = p.stdout.read(1)
            if not char:
                break
            seen += char
        p.send_signal(signal.SIGTERM)  # input() wrote its prompt: it waits for the operator
        _, err = p.communicate(timeout=30)
    finally:
        done.set()
        t.join(5)
        p.kill()
    assert p.returncode == 130 and "interrupted at a prompt" in err and "resume" in err, err


def _children(pid: int) -> list[int]:
    kids = []
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                if int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    kids.append(int(proc.name))
            except (OSError, ValueError, IndexError):
                pass
    return kids


def _alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.sumo
def test_the_view_ends_with_its_session_even_after_kill_9(tmp_path):
    pytest.importorskip("pygame")
    port = free_port()
    done, t = _emulator_thread(port, "constant:0.2")
    env = {**ENV, "DISPLAY": os.environ.get("DISPLAY", ":fake"), "SDL_VIDEODRIVER": "dummy"}
    p = subprocess.Popen(
        [
            *CLI,
            "live",
            str(RING_YAML),
            "--condition",
            "manual",
            "--duration",
            "60",
            "--listen",
            f"127.0.0.1:{port}",
            "--view",
            "window",
            "--out",
            str(tmp_path / "run"),
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        deadline, views = time.time() + 60, []
        while not views and time.time() < deadline:
            time.sleep(0.2)
            views = _children(p.pid)
        assert views, "no view process"
        time.sleep(3.0)
        p.kill()
        p.wait(10)
        deadline = time.time() + 10
        while _alive(views[0]) and time.time() < deadline:
            time.sleep(0.1)
        assert not _alive(views[0]), "the view outlived its session"
    finally:
        done.set()
        t.join(5)
        for pid in _children(p.pid) + (views if "views" in locals() else []):
            with __import__("contextlib").suppress(OSError):
                os.kill(pid, signal.SIGKILL)


SLOW = [[0.0, -42.0, 0.0, 5.0, 5.0], [20.0, -37.0, 0.5, 5.0, 5.0]]
JUNK = encode_scene(10**9, 0.0, ["x"], [[0.0, 0.0, 0.0, 25.0, 5.0]], 42.0)  # a newer seq


def scene(seq: int) -> bytes:
    return encode_scene(seq, 0.02 * seq, ["ego", "a"], SLOW, 42.0)


def start_view(port: int) -> subprocess.Popen:
    """``hsc-cosim view`` off-screen on ``port``, once it reads its socket: the session's
    first scene (seq 0) was sent and read (its sender is the view's peer)."""
    view = subprocess.Popen(
        [*CLI, "view", "--listen", f"127.0.0.1:{port}", "--fps", "30", "--size", "320x240"],
        env={**ENV, "SDL_VIDEODRIVER": "dummy"},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    until(lambda: udp_socket_state(port) is not None, "the view's socket bound")
    return view


def view_counts(out: str) -> dict[str, int]:
    """The view's closing line as numbers: frames, scenes, dropped, behind, last."""
    m = re.fullmatch(
        r"view: (\d+) frames at [\d.]+ fps, (\d+) scenes, (\d+) datagrams "
        r"dropped, (\d+) frames behind, last scene (\d+|None)\n",
        out,
    )
    assert m, out
    keys = ("frames", "scenes", "dropped", "behind", "last")
    return {k: -1 if v == "None" else int(v) for k, v in zip(keys, m.groups(), strict=True)}


def udp_socket_state(port: int) -> tuple[int, int] | None:
    """The kernel's ``(bytes queued, datagrams dropped)`` of the UDP socket bound to
    127.0.0.1:``port`` (``/proc/net/udp``), None while none is bound."""
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        f = line.split()
        if f[1] == f"0100007F:{port:04X}":
            return int(f[4].split(":")[1], 16), int(f[-1])
    return None


def until(condition, what: str, timeout_s: float = 60.0) -> None:
    """Wait for ``condition()`` (a generous bound: a failure, never a measurement)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"{what} within {timeout_s:g} s"
        time.sleep(0.01)


def read_all(port: int, what: str) -> None:
    until(lambda: udp_socket_state(port)[0] == 0, what)


def test_the_view_reads_a_queued_flood_before_its_next_frame(tmp_path):
    """Every frame draws the session's newest scene that had arrived when it began: a
    flood queued while the view is stopped (no clock involved) is read before the next
    frame, none drawn behind it, and only the session's scenes are taken."""
    pytest.importorskip("pygame")
    port = free_port()
    view = start_view(port)
    session, intruder = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    to = ("127.0.0.1", port)
    try:
        session.sendto(scene(0), to)
        read_all(port, "the view reading its socket")
        view.send_signal(signal.SIGSTOP)
        until(
            lambda: Path(f"/proc/{view.pid}/stat").read_text().rpartition(")")[2].split()[0] == "T",
            "the view stopped",
        )
        for seq in range(1, 50):  # 245 datagrams queued (a default buffer holds 256)
            for _ in range(2):
                intruder.sendto(JUNK, to)
                intruder.sendto(b"garbage", to)
            session.sendto(scene(seq), to)
        assert udp_socket_state(port)[1] == 0, "the kernel dropped part of the queue"
        view.send_signal(signal.SIGCONT)
        read_all(port, "the view reading the queue")
        view.send_signal(signal.SIGTERM)
        out, err = view.communicate(timeout=60)
    finally:
        view.kill()
        session.close()
        intruder.close()
    assert view.returncode == 0, err
    n = view_counts(out)
    assert n["scenes"] == 50 and n["dropped"] == 4 * 49 and n["last"] == 49, out
    assert n["behind"] == 0, out  # was 64 datagrams a frame: four frames drawn behind


def test_the_view_draws_only_the_sessions_stream_and_survives_a_flood(tmp_path):
    """A second sender (any local process) never replaces the scene, even flooding the
    port; the view keeps drawing, ends on SIGTERM, and its last frame is the session's
    latest scene."""
    pytest.importorskip("pygame")
    port = free_port()
    view = start_view(port)
    session, intruder = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    to = ("127.0.0.1", port)
    stop_flood = threading.Event()

    def flood() -> None:
        while not stop_flood.is_set():
            for _ in range(200):
                intruder.sendto(JUNK, to)
                intruder.sendto(b"garbage", to)

    flooder = threading.Thread(target=flood, daemon=True)
    try:
        session.sendto(scene(0), to)
        read_all(port, "the view reading its socket")
        flooder.start()
        for seq in range(1, 50):  # the session's stream beside the flood (some may be lost)
            session.sendto(scene(seq), to)
            time.sleep(0.02)
        stop_flood.set()
        flooder.join(5)
        read_all(port, "the view reading the rest of the flood")
        session.sendto(scene(50), to)
        read_all(port, "the view reading the session's latest scene")
        view.send_signal(signal.SIGTERM)
        out, err = view.communicate(timeout=60)
    finally:
        stop_flood.set()
        view.kill()
        session.close()
        intruder.close()
    assert view.returncode == 0, err
    n = view_counts(out)
    assert n["last"] == 50 and 2 <= n["scenes"] <= 51 and n["frames"] > 0, out


def test_study_errors_name_human_studies(tmp_path):
    human = tmp_path / "human"
    add_participant(human, load_scenario(RING_YAML), 1, ("manual",))
    with pytest.raises(StudyError, match="a human study"):
        from hsc_cosim.studies.run import run_study

        run_study(
            load_scenario(RING_YAML), human, participants=1, conditions=("manual",), resume=True
        )


@pytest.mark.sumo
def test_live_in_sumo_gui_ends_and_writes_its_records(tmp_path, xvfb):
    """``live --gui`` under a virtual screen: sumo-gui follows the ego, the session ends
    on time and writes everything (libsumo's own GUI hung for ever in close)."""
    port = free_port()
    done, t = _emulator_thread(port, "constant:0.2")
    out = tmp_path / "gui"
    try:
        r = subprocess.run(
            [
                *CLI,
                "live",
                str(RING_YAML),
                "--condition",
                "haptic",
                "--gui",
                "--duration",
                "8",
                "--listen",
                f"127.0.0.1:{port}",
                "--out",
                str(out),
            ],
            capture_output=True,
            text=True,
            timeout=120,
            env={**ENV, "DISPLAY": xvfb},
        )
    finally:
        done.set()
        t.join(5)
    assert r.returncode == 0, r.stdout + r.stderr
    run = json.loads((out / "run.json").read_text())
    assert run["ended_by"] == "duration" and run["steps"] == 80
    assert (out / "trajectories.parquet").exists() and (out / "ego.parquet").exists()
