"""The human protocol: order, questionnaire, scene stream, driver's view, pedal set-up,
and a whole protocol for two participants (real SUMO, the pedal emulator)."""

import io
import itertools
import json
import math
import os
import subprocess
import sys
import threading
import time
from collections import Counter

import numpy as np
import pandas as pd
import pytest
from hsc_cosim.analysis.acceptance import acceptance_tests
from hsc_cosim.sumo_net.ring import ring_pose
from scipy import stats as sps

from hsc_cosim.lab import questionnaire as acceptance
from hsc_cosim.lab.experiment import (
    ProtocolError,
    latin_square,
    parse_order,
    participant_order,
    steps,
)
from hsc_cosim.lab.pedal_calibration import PedalCalibration
from hsc_cosim.lab.pedal_emulator import make_profile, run_emulator
from hsc_cosim.lab.wire import MAX_SCENE_BYTES, encode_scene, parse_scene
from tests.conftest import RING_YAML
from tests.lab.test_live import free_port


def test_latin_square_is_balanced():
    rows = latin_square()
    assert len(rows) == 6 and len(set(rows)) == 6
    for pos in range(3):  # each condition at each position equally often
        assert set(Counter(r[pos] for r in rows).values()) == {2}
    follows = Counter(p for r in rows for p in itertools.pairwise(r))
    assert len(follows) == 6 and set(follows.values()) == {2}  # first-order carry-over
    four = latin_square(("a", "b", "c", "d"))  # even n: one square suffices
    assert len(four) == 4 and set(
        Counter(p for r in four for p in itertools.pairwise(r)).values()
    ) == {1}
    assert [participant_order(k, "latin", 1) for k in (1, 7)] == [rows[0], rows[0]]
    assert participant_order(2, "latin", 1) == rows[1]
    assert participant_order(5, "random", 3) == participant_order(5, "random", 3)
    assert {participant_order(k, "random", 3) for k in range(1, 40)} == set(
        itertools.permutations(("manual", "haptic", "automated"))
    )
    assert parse_order("H,a,manual") == ("haptic", "automated", "manual")
    for bad in ("M,H", "M,H,H", "M,H,A,M", "x,y,z", ""):
        with pytest.raises(ProtocolError):
            parse_order(bad)
    kinds = [str(s) for s in steps(("haptic", "manual", "automated"))]
    assert kinds == [
        "practice drive",
        "haptic drive",
        "questionnaire (haptic)",
        "manual drive",
        "automated drive",
        "questionnaire (automated)",
    ]


def test_van_der_laan_scoring_worked_example(tmp_path):
    # as given: useful +2, pleasant +1, bad-good -2 (good), nice +1, effective +2,
    # irritating-likeable -1 (likeable), assisting +2, undesirable-desirable -2 (desirable),
    # alertness 0; items 3, 6, 8 flip: +2, +1, +2
    ratings = [2, 1, -2, 1, 2, -1, 2, -2, 0]
    use, sat = acceptance.scores(ratings)
    assert use == pytest.approx((2 + 2 + 2 + 2 + 0) / 5) and sat == pytest.approx(5 / 4)
    assert acceptance.scores([-2] * 9) == pytest.approx(
        ((-2 + 2 - 2 - 2 - 2) / 5, (-2 - 2 + 2 + 2) / 4)
    )
    for bad in ("3", "x", "1.5", ""):
        with pytest.raises(acceptance.AnswerError):
            acceptance.parse_rating(bad)
    answers = iter(["", "3", "two", *map(str, ratings)])
    said: list[str] = []
    assert acceptance.ask("haptic", lambda _: next(answers), said.append) == ratings
    assert sum("not a rating" in s for s in said) == 3  # each bad answer asked again
    acceptance.store(tmp_path, acceptance.row(2, "haptic", ratings))
    acceptance.store(tmp_path, acceptance.row(1, "automated", [0] * 9))
    with pytest.raises(acceptance.AnswerError, match="never replaced"):
        acceptance.store(tmp_path, acceptance.row(2, "haptic", [1] * 9))
    table = acceptance.read(tmp_path)
    assert list(zip(table["participant"], table["system"], strict=True)) == [
        (1, "automated"),
        (2, "haptic"),
    ]
    assert table.loc[1, "item_1"] == 2 and acceptance.answered(tmp_path, 2, "haptic")
    path = tmp_path / acceptance.FILE
    path.write_text(path.read_text().replace(",1.6,1.25", ",1.9,1.25"))  # a score edited by hand
    with pytest.raises(acceptance.AnswerError, match="do not match"):
        acceptance.read(tmp_path)
    with pytest.raises(acceptance.AnswerError):
        acceptance.row(1, "manual", ratings)


def test_acceptance_tests_are_scipys_with_the_papers_beside():
    rng = np.random.default_rng(4)
    rows = []
    for k in range(1, 13):
        for system in ("haptic", "automated"):
            rows.append(acceptance.row(k, system, rng.integers(-1, 3, 9).tolist()))
    table = pd.DataFrame(rows)
    tests = acceptance_tests(table).set_index(["score", "test"])
    h = table[table.system == "haptic"].set_index("participant")
    a = table[table.system == "automated"].set_index("participant")
    assert tests.loc[("usefulness", "haptic"), "t"] == pytest.approx(
        sps.ttest_1samp(h["usefulness"], 0).statistic
    )
    assert tests.loc[("satisfaction", "haptic vs automated"), "p"] == pytest.approx(
        sps.ttest_rel(h["satisfaction"], a["satisfaction"]).pvalue
    )
    assert tests.loc[("usefulness", "haptic"), "paper_t"] == "8.0656"
    assert (tests["n"] == 12).all()


def test_scene_datagrams_are_bounded_and_parse():
    ring = np.linspace(0.0, 250.0, 60)
    x, y, yaw = ring_pose(ring, 42.0)
    poses = np.column_stack([x, y, yaw, np.full(60, 6.5), np.full(60, 5.0)])
    ids = [f"car{i:03d}" for i in range(60)]
    data = encode_scene(7, 12.34, ids, poses, 42.0)
    assert len(data) <= MAX_SCENE_BYTES
    scene = parse_scene(data)
    assert scene["seq"] == 7 and scene["ego"] == "car000" and scene["road"]["radius_m"] == 42.0
    assert 5 < len(scene["vehicles"]) < 60  # the farthest left out to fit
    assert scene["vehicles"][0][0] == "car000"
    assert scene["vehicles"][1][1:3] == pytest.approx([x[1], y[1]], abs=1e-3)
    assert parse_scene(b'{"v": 1, "seq": 3}') is None  # a command, not a scene
    assert parse_scene(b"\xff") is None
    for bad in (
        b'{"v":1,"type":"scene","vehicles":[["a",1,2,3,4,"x"]]}',
        b'{"v":1,"type":"scene","vehicles":[]}',
        b'{"v":true,"type":"scene"}',
        b'{"v":1,"type":"scene","vehicles":[["a",1,2,3,4,1e999]]}',
        b'{"v":1,"type":"scene","road":{"radius_m":-1},"vehicles":[["a",1,2,3,4,5]]}',
        b"[" * 100000,
    ):
        assert parse_scene(bad) is None
    # ring poses: counter-clockwise from the bottom, yaw along the travel
    px, py, pyaw = ring_pose(np.array([0.0, math.pi * 42.0 / 2]), 42.0)
    assert px == pytest.approx([0.0, 42.0], abs=1e-9) and py == pytest.approx([-42.0, 0.0])
    assert pyaw == pytest.approx([0.0, math.pi / 2])


def car_pixels(path) -> int:
    import pygame

    img = pygame.surfarray.array3d(pygame.image.load(str(path))).astype(int)
    red = (img[..., 0] > 180) & (img[..., 1] < 70) & (img[..., 2] < 70)
    return int(red.sum())


def test_driver_view_draws_the_leader_to_scale_off_screen(tmp_path, monkeypatch):
    pytest.importorskip("pygame")  # the lab extra; make test installs it
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    from hsc_cosim.lab.view import Camera, DriverView, project

    cam = Camera(640, 360)
    view = DriverView(cam)
    sizes, pixels = [], []
    try:
        for gap in (30.0, 15.0, 6.0):
            x, y, yaw = ring_pose(np.array([0.0, gap + 5.0]), 42.0)
            poses = np.column_stack([x, y, yaw, [6.0, 6.0], [5.0, 5.0]])
            rect = project(poses, cam)
            assert len(rect) == 1
            sizes.append(rect[0][3])
            view.draw(
                {"vehicles": [["ego", *poses[0]], ["lead", *poses[1]]], "road": {"radius_m": 42.0}}
            )
            shot = tmp_path / f"gap{gap:g}.png"
            view.screenshot(shot)
            pixels.append(car_pixels(shot))
        view.draw(None)  # before the first scene: a waiting message, no error
    finally:
        view.close()
    assert sizes[0] < sizes[1] < sizes[2]  # nearer: drawn larger
    assert sizes[1] / sizes[0] == pytest.approx(2.0, rel=0.15)  # f w / d, about
    assert 0 < pixels[0] < pixels[1] < pixels[2]
    import pygame

    img = pygame.surfarray.array3d(pygame.image.load(str(tmp_path / "gap15.png")))
    assert img.reshape(-1, 3).std(axis=0).min() > 10  # not blank: sky, road, car, dial


def test_pedal_calibration_maps_rest_and_full_travel(tmp_path):
    cal = PedalCalibration(0.1, 0.9, 0.95, 0.15)  # the brake reads backwards
    assert cal.apply(0.1, 0.95) == (0.0, 0.0)
    assert cal.apply(0.5, 0.55) == pytest.approx((0.5, 0.5))
    assert cal.apply(1.0, 0.0) == (1.0, 1.0)  # clipped
    cal.save(tmp_path / "cal.json", "udp")
    assert PedalCalibration.load(tmp_path / "cal.json") == cal
    with pytest.raises(ValueError):
        PedalCalibration(0.5, 0.52, 0.0, 1.0)  # the pedal did not move
    (tmp_path / "bad.json").write_text('{"accelerator_rest": "x"}')
    with pytest.raises(ValueError, match="not a pedal calibration"):
        PedalCalibration.load(tmp_path / "bad.json")


def emulator(port: int, profile, seconds: float, scenes: list | None = None):
    """The real emulator in a thread; ``profile`` is its spelling or a callable."""
    done = threading.Event()
    t = threading.Thread(
        target=run_emulator,
        daemon=True,
        kwargs={
            "target": ("127.0.0.1", port),
            "profile": make_profile(profile) if isinstance(profile, str) else profile,
            "rate_hz": 100.0,
            "duration_s": seconds,
            "stop": done.is_set,
            "on_scene": scenes.append if scenes is not None else None,
        },
    )
    t.start()
    return done, t


def pedal_check(profile, out, sample_s: float) -> int:
    """``hsc-cosim pedal-check`` against an emulator thread playing ``profile``."""
    from hsc_cosim.cli import main

    port = free_port()
    done, t = emulator(port, profile, 600.0)
    try:
        return main(
            [
                "pedal-check",
                "--listen",
                f"127.0.0.1:{port}",
                "--out",
                str(out),
                "--sample",
                str(sample_s),
            ]
        )
    finally:
        done.set()
        t.join(5)


def test_pedal_check_writes_a_calibration(tmp_path, monkeypatch, capsys):
    from hsc_cosim.cli import main

    monkeypatch.setattr("sys.stdin", io.StringIO("\n\n\n"))
    out = tmp_path / "cal.json"
    rc = pedal_check("constant:0.2,0.1", out, 0.1)
    # a pedal that never moves gives no calibration, and says so
    assert rc == 1 and not out.exists() and "did not move" in capsys.readouterr().err
    assert main(["pedal-check", "--sample", "99"]) == 2


class HeldPedal:
    """A pedal the test moves: the emulator sends its position at every tick, and
    :meth:`move` returns once a datagram with the new position has been sent (whatever
    the machine's load)."""

    def __init__(self, position: tuple[float, float]) -> None:
        self.position, self.sent = position, 0
        self.cv = threading.Condition()

    def __call__(self, t_s: float) -> tuple[float, float]:
        with self.cv:
            self.sent += 1  # the call before this one has been sent
            self.cv.notify_all()
            return self.position

    def move(self, position: tuple[float, float]) -> None:
        with self.cv:
            self.position, after = position, self.sent + 2
            assert self.cv.wait_for(lambda: self.sent >= after, timeout=120)


def test_pedal_check_calibrates_a_pedal_that_moves(tmp_path, monkeypatch):
    """The emulated pedal rests at (0.1, 0.05); at the second Enter it holds the
    accelerator at 0.9, at the third the brake at 0.8 (the person moves, then presses)."""
    pedal = HeldPedal((0.1, 0.05))
    moves = iter(((0.1, 0.05), (0.9, 0.05), (0.1, 0.8)))

    def enter(prompt: str) -> str:
        pedal.move(next(moves))
        return ""

    monkeypatch.setattr("builtins.input", enter)
    out = tmp_path / "cal.json"
    assert pedal_check(pedal, out, 0.2) == 0
    cal = PedalCalibration.load(out)
    got = (cal.accelerator_rest, cal.accelerator_full, cal.brake_rest, cal.brake_full)
    assert got == pytest.approx((0.1, 0.9, 0.05, 0.8))
    assert json.loads(out.read_text())["source"] == "udp"


@pytest.mark.sumo
def test_live_with_the_drivers_view_in_its_own_process(tmp_path):
    """``--view window`` starts ``hsc-cosim view`` (here off-screen), streams the scene
    to it and ends it with the session; the view reports what it drew."""
    pytest.importorskip("pygame")
    port = free_port()
    done, t = emulator(port, "constant:0.2", 60.0)
    env = {
        **os.environ,
        "DISPLAY": os.environ.get("DISPLAY", ":fake"),
        "SDL_VIDEODRIVER": "dummy",
        "PYTHONUNBUFFERED": "1",
    }
    try:
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "hsc_cosim.cli",
                "live",
                str(RING_YAML),
                "--condition",
                "haptic",
                "--listen",
                f"127.0.0.1:{port}",
                "--duration",
                "4",
                "--view",
                "window",
                "--out",
                str(tmp_path / "run"),
            ],
            capture_output=True,
            text=True,
            timeout=120,
            env=env,
        )
    finally:
        done.set()
        t.join(5)
    assert r.returncode == 0, r.stderr
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("view:"))
    frames, scenes = int(line.split()[1]), int(line.split(",")[1].split()[0])
    assert frames > 10 and scenes > 50, line
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["live"]["scene"]["datagrams"] == 200  # 4 s at 50 Hz
    assert run["live"]["pacing"]["substeps"] == 200


def experiment(study, k: int, stdin: str, port: int, extra=()) -> subprocess.CompletedProcess:
    cmd = [
        sys.executable,
        "-m",
        "hsc_cosim.cli",
        "experiment",
        str(RING_YAML),
        "--participant",
        str(k),
        "--out",
        str(study),
        "--listen",
        f"127.0.0.1:{port}",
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
        "--practice",
        "2",
        "--scene",
        "peer",
        *extra,
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.run(cmd, input=stdin, capture_output=True, text=True, timeout=300, env=env)


@pytest.mark.sumo
def test_whole_protocol_for_two_participants_then_the_report(tmp_path):
    """Two participants through practice, three conditions in their Latin-square order
    and the questionnaires; one interrupted (its operator input ends) and resumed; then
    ``analyze`` writes the report with the acceptance table."""
    from hsc_cosim.cli import main

    study = tmp_path / "human"
    answers = {
        1: ([2, 1, -2, 1, 2, -1, 2, -2, 0], [1, 1, -1, 0, 1, 0, 1, -1, 1]),
        2: ([1, 2, -1, 2, 1, -2, 1, -1, 1], [0, 1, 0, 1, 1, -1, 2, 0, 0]),
    }
    rows = latin_square()
    scenes: list[dict] = []
    for k in (1, 2):
        order = rows[k - 1]
        lines = []
        ratings = dict(zip(("haptic", "automated"), answers[k], strict=True))
        lines.append("")  # practice
        for c in order:
            lines.append("")  # the operator starts the drive
            if c in ratings:
                lines += [str(r) for r in ratings[c]]
        port = free_port()
        done, t = emulator(port, "constant:0.25", 200.0, scenes)
        try:
            if k == 2:  # the operator's input ends after the practice and the first drive
                cut = experiment(study, k, "\n".join(lines[:2]) + "\n", port)
                assert cut.returncode == 1, cut.stderr  # the input ended: not an interrupt
                assert "resume" in cut.stdout + cut.stderr
                first = study / "runs" / f"02-{order[0]}" / "run.json"
                stamp = first.stat().st_mtime_ns
                lines = lines[2:]  # resumes with the next step (the first drive is done)
            r = experiment(study, k, "\n".join(lines) + "\n", port)
        finally:
            done.set()
            t.join(5)
        assert r.returncode == 0, r.stdout + r.stderr
        assert f"order {', '.join(order)}" in r.stdout
    assert first.stat().st_mtime_ns == stamp  # the resumed protocol did not redo it
    protocol = json.loads((study / "protocol.json").read_text())
    assert [tuple(protocol["participants"][str(k)]["order"]) for k in (1, 2)] == rows[:2]
    for k in (1, 2):
        assert (
            json.loads((study / "runs" / f"0{k}-practice" / "run.json").read_text())["scenario"][
                "duration_s"
            ]
            == 2.0
        )
    table = acceptance.read(study)
    assert len(table) == 4
    got = table.set_index(["participant", "system"])
    assert [int(got.loc[(1, "haptic"), f"item_{i}"]) for i in range(1, 10)] == answers[1][0]
    assert scenes and all(len(json.dumps(s)) <= MAX_SCENE_BYTES + 200 for s in scenes[:50])
    assert scenes[0]["ego"] == "ego" and len(scenes[0]["vehicles"]) > 5
    run = json.loads((study / "runs" / "01-haptic" / "run.json").read_text())
    assert run["live"]["scene"]["datagrams"] > 100 and run["live"]["scene"]["max_bytes"] <= 1400
    again = experiment(study, 1, "", free_port())  # a finished participant: nothing to do
    assert again.returncode == 0 and again.stdout.count(": done") == 6, again.stderr
    assert main(["analyze", str(study)]) == 0
    report = (study / "report.md").read_text()
    assert "Human participants" in report and "## Acceptance (Van der Laan)" in report
    assert "| usefulness | haptic | 2 |" in report and "8.0656" in report
    assert (study / "figures" / "acceptance.png").exists()
    metrics = pd.read_csv(study / "metrics.csv")
    assert len(metrics) == 6 and (metrics["status"] == "ok").all()  # practice not analysed
    # human beside synthetic participants, in one report
    synth = tmp_path / "synthetic"
    assert (
        main(
            [
                "study",
                str(RING_YAML),
                "--participants",
                "3",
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
                "--out",
                str(synth),
            ]
        )
        == 0
    )
    assert main(["analyze", str(study), "--compare", str(synth)]) == 0
    report = (study / "report.md").read_text()
    assert "## Compared with `synthetic`" in report and "The scenarios differ" not in report
    assert "(2) |" in report and "(3) |" in report  # this study's n, the other's n
    other = tmp_path / "other.yaml"
    other.write_text(RING_YAML.read_text().replace("seed: 1", "seed: 2", 1))
    assert main(["study", str(RING_YAML), "--out", str(study), "--force"]) == 2  # human data
    assert len(acceptance.read(study)) == 4
    bad = subprocess.run(
        [
            sys.executable,
            "-m",
            "hsc_cosim.cli",
            "experiment",
            str(other),
            "--participant",
            "3",
            "--out",
            str(study),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2 and "another study" in bad.stderr
    time.sleep(0)


def test_experiment_and_view_bad_input(tmp_path, capsys):
    from hsc_cosim.cli import main

    base = ["experiment", str(RING_YAML), "--out", str(tmp_path / "lab")]
    for bad in (
        ["--participant", "0"],
        ["--participant", "1", "--order", "M,M,A"],
        ["--participant", "1", "--practice", "0"],
        ["--participant", "1", "--force"],
        ["--participant", "1", "--scene-hz", "0"],
    ):
        assert main([*base, *bad]) == 2
    highway = RING_YAML.parent / "phantom_highway.yaml"
    assert main(["experiment", str(highway), "--participant", "1", "--out", str(tmp_path)]) == 2
    for bad in (["--size", "12x"], ["--size", "100000x10"], ["--fps", "0"], ["--duration", "-1"]):
        assert main(["view", *bad]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 10 and all(line.startswith("hsc-cosim: error:") for line in err)
    assert not (tmp_path / "lab").exists()  # nothing written for bad input
