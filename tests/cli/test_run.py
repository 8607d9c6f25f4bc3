"""`hsc-cosim run` as a careless user and an attacker meet it, with the real SUMO: output
directories, bad flags, pedal traces, sessions that end by an error, full disks."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hsc_cosim import __version__
from hsc_cosim.cli import main
from hsc_cosim.session.record import SessionError
from hsc_cosim.session.ring import run_session
from hsc_cosim.storage.rundir import read_table, verify_run
from tests.conftest import RING_YAML, ROOT

pytestmark = pytest.mark.sumo
RUN = ["run", str(RING_YAML), "--duration", "20"]


def one_error_line(capsys, needle: str) -> str:
    err = [line for line in capsys.readouterr().err.strip().splitlines() if line]
    assert len(err) == 1 and err[0].startswith("hsc-cosim: error:") and needle in err[0], err
    return err[0]


def test_an_existing_run_directory_is_refused_then_replaced_whole(tmp_path, capsys):
    out = tmp_path / "run"
    assert main([*RUN, "--out", str(out), "--format", "csv"]) == 0
    before = (out / "run.json").read_bytes()
    capsys.readouterr()
    assert main([*RUN, "--out", str(out)]) == 2
    one_error_line(capsys, "already holds a run; use --force")
    assert (out / "run.json").read_bytes() == before  # nothing lost
    assert main([*RUN, "--out", str(out), "--force"]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        ".lock",
        "ego.parquet",
        "metrics.json",
        "run.json",
        "sumo",
        "trajectories.parquet",
    ]  # no stale ego.csv beside ego.parquet
    assert verify_run(out)[1] is None
    (out / "notes.txt").write_text("mine")
    capsys.readouterr()
    assert main([*RUN, "--out", str(out), "--force"]) == 2  # --force never deletes what is not ours
    one_error_line(capsys, "notes.txt")
    assert (out / "notes.txt").read_text() == "mine"


@pytest.mark.sumo
def test_a_run_on_a_network_with_signals_is_replaced_by_force(tmp_path):
    """SUMO's own example with traffic lights (``signals.json`` in its run): ``--force``
    replaces the run, it does not take the lights' file for a stranger's."""
    import sumo

    cfg = Path(sumo.__file__).parent / "tools" / "game" / "cross.sumocfg"
    out = tmp_path / "run"
    args = ["run", str(cfg), "--penetration", "0.1", "--duration", "20", "--out", str(out)]
    assert main(args) == 0
    assert (out / "signals.json").exists()
    assert main([*args, "--force"]) == 0
    assert verify_run(out)[1] is None


def test_default_directories_are_unique_per_participant_and_population(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for extra in ([], ["--participant", "3"], ["--population-seed", "2"], ["--seed", "4"]):
        assert main([*RUN, "--condition", "manual", *extra]) == 0
    assert main([*RUN, "--condition", "idm"]) == 0
    # the command line's other settings name the directory too (a second value is not refused)
    assert main([*RUN, "--condition", "idm", "--set", "traffic.tau_s=1.2"]) == 0
    assert main([*RUN, "--condition", "idm", "--set", "traffic.tau_s=1.3"]) == 0
    names = sorted(p.name for p in (tmp_path / "results").iterdir())
    d = "duration_s=20.0"
    assert names == [
        f"ring-idm-seed1-{d}",
        f"ring-idm-seed1-{d}+traffic.tau_s=1.2",
        f"ring-idm-seed1-{d}+traffic.tau_s=1.3",
        f"ring-manual-seed1-p1-pop1-{d}",
        f"ring-manual-seed1-p1-pop2-{d}",
        f"ring-manual-seed1-p3-pop1-{d}",
        f"ring-manual-seed4-p1-pop1-{d}",
    ]


@pytest.mark.parametrize(
    "flags, needle",
    [
        (["--duration", "inf"], "--duration: Input should be a finite number"),
        (["--duration", "1e-9"], "--duration: shorter than one step"),
        (["--duration", "1e15"], "--duration: Input should be less than or equal to 86400"),
        (["--participant", "0"], "--participant: Input should be greater than or equal to 1"),
        (["--seed", "2147483648"], "--seed: Input should be less than or equal to 2147483647"),
        (["--population-seed", "-1"], "--population-seed: Input should be greater"),
        (["--set", "vehicle.mass_kg=.inf"], "--set vehicle.mass_kg: Input should be a finite"),
        (["--set", "name=../../escaped"], "--set name: String should match pattern"),
        (["--penetration", "0.1"], "--penetration: not a key of this scenario"),
        (["--condition", "idm", "--pedal-trace", "x.csv"], "--pedal-trace: needs a co-sim"),
    ],
)
def test_bad_flags_are_one_line_naming_the_flag(tmp_path, capsys, flags, needle):
    assert main([*RUN[:2], *flags, "--out", str(tmp_path / "o")]) == 2
    line = one_error_line(capsys, needle)
    assert "ring.yaml" not in line  # the flag is to blame, not the file
    assert not (tmp_path / "o").exists()


def _in_private_mount(script: str) -> subprocess.CompletedProcess:
    """Run ``script`` in its own mount namespace (a tmpfs there is ours alone)."""
    if shutil.which("unshare") is None:
        pytest.fail("util-linux unshare is needed for the disk tests")
    cmd = ["unshare", "--mount", "--map-root-user", "--propagation", "private", "sh", "-c", script]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300)


def test_unusable_output_directories_are_one_line(tmp_path, capsys):
    afile = tmp_path / "a-file"
    afile.write_text("")
    assert main([*RUN, "--out", str(afile)]) == 2
    one_error_line(capsys, "a-file: exists and is not a directory")
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    cli = f"{sys.executable} -m hsc_cosim.cli run {RING_YAML} --duration 100"
    for options, needle in (
        ("ro,size=1m", "Read-only file system"),
        ("size=200k", "No space left on device"),
    ):
        proc = _in_private_mount(
            f"mount -t tmpfs -o {options} tmpfs {mnt} && {cli} --out {mnt}/run"
        )
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2, proc.stderr
        assert len(lines) == 1 and needle in lines[0] and f"{mnt}/run" in lines[0], lines
        assert "Traceback" not in proc.stderr


class FailingPedal:
    """A pedal input that breaks (or is interrupted) at ``t_fail_s``."""

    name = "FailingPedal"

    def __init__(self, t_fail_s: float, error: BaseException, value: float = 0.2) -> None:
        self.t_fail_s, self.error, self.value = t_fail_s, error, value
        self.in_control = True
        self.accelerator_force_n = self.brake_force_n = self.driver_brake = float("nan")

    def read(self, t_s: float, dt_s: float) -> tuple[float, float]:
        if t_s >= self.t_fail_s:
            raise self.error
        return self.value, 0.0


@pytest.mark.parametrize(
    "error, ended",
    [(RuntimeError("pedal bridge bug"), "error"), (KeyboardInterrupt(), "interrupted")],
)
def test_a_session_that_breaks_writes_what_it_recorded(ring_scenario, tmp_path, error, ended):
    scn = ring_scenario.model_copy(update={"duration_s": 60.0})
    out = tmp_path / "broken"
    with pytest.raises(SessionError if ended == "error" else KeyboardInterrupt):
        run_session(scn, "manual", out, pedal_input=FailingPedal(12.0, error))
    info, reason = verify_run(out)
    assert info["ended_by"] == ended and "did not finish" in reason
    assert set(info["files"]) == {
        "trajectories.parquet",
        "ego.parquet",
        "metrics.json",
        "sumo/sumo.log",
        "sumo/ring.net.xml",
    }
    for name, rec in info["files"].items():  # every recorded file is whole
        assert (out / name).stat().st_size == rec["bytes"]
    ego = read_table(out, "ego")
    assert ego["t_s"].iloc[-1] == pytest.approx(12.0) and len(ego) == info["steps"] == 120
    assert len(read_table(out, "trajectories")) == 120 * 21
    if ended == "error":
        assert "pedal bridge bug" in info["error"]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["ego_speed_std_mps"] is None and metrics["warnings"]


def test_non_finite_physics_ends_the_session_as_an_error(ring_scenario, tmp_path):
    out = tmp_path / "nan"
    with pytest.raises(SessionError, match=r"non-finite|speed nan"):
        run_session(
            ring_scenario.model_copy(update={"duration_s": 20.0}),
            "manual",
            out,
            pedal_input=FailingPedal(1e9, RuntimeError(), value=float("nan")),
        )
    info = json.loads((out / "run.json").read_text())
    assert info["ended_by"] == "error" and info["steps"] == 1


def test_pedal_traces_say_what_they_do_or_are_refused(tmp_path, capsys):
    trace = tmp_path / "t.csv"
    out = tmp_path / "o"
    args = [*RUN[:2], "--duration", "30", "--condition", "manual", "--out", str(out)]
    for text, needle in (
        ("t_s,accelerator,brake\n-5,0.3,0\n40,0.3,0\n", "[0, 1e6]"),
        ("t_s,accelerator,brake\n0,0.3,0\n1e300,0.3,0\n", "[0, 1e6]"),
        ("t_s,accelerator,brake\n0,0.3,0\n", "two or more rows"),
        ("t_s,accelerator,brake\n0,0.3,0\n20,0.3,0\n", "ends at 20 s, the session lasts 30 s"),
        ("t_s,accelerator,brake\n0,0.3,0\n40,1.3,0\n", "[0, 1]"),
    ):
        trace.write_text(text)
        assert main([*args, "--pedal-trace", str(trace)]) == 2, text
        one_error_line(capsys, needle)
    trace.write_text("t_s, accelerator, brake, note\n0, 0.3, 0, a\n40, 0.3, 0, b\n")
    assert main([*args, "--pedal-trace", str(trace)]) == 0  # the README's header, spaces too
    assert "ignoring column(s) note" in capsys.readouterr().err


def test_a_trace_supervises_the_automation(tmp_path, capsys):
    trace = tmp_path / "t.csv"
    trace.write_text("t_s,accelerator,brake\n0,0,0\n30,0,0\n30.02,0,0.6\n60,0,0.6\n")
    out = tmp_path / "o"
    args = [*RUN[:2], "--duration", "60", "--condition", "automated", "--out", str(out)]
    assert main([*args, "--pedal-trace", str(trace)]) == 0
    assert "the automation drives until the trace presses" in capsys.readouterr().out
    info = json.loads((out / "run.json").read_text())
    assert info["pedal_source"] == "SupervisedTracePedals"
    ego = read_table(out, "ego")
    before, after = ego[ego["t_s"] < 29.9], ego[ego["t_s"] > 31]
    assert before["accelerator"].max() > 0.05  # the automation drove (the trace is released)
    assert (after["brake"] == 0.6).all() and after["speed_mps"].iloc[-1] == 0.0


def test_help_and_version(capsys):
    with pytest.raises(SystemExit):
        main(["--version"])
    assert capsys.readouterr().out.strip() == f"hsc-cosim {__version__}"
    for command in ([], ["run"], ["study"], ["live"], ["analyze"]):
        with pytest.raises(SystemExit):
            main([*command, "--help"])
        text = capsys.readouterr().out
        assert "``" not in text
        options = [line for line in text.splitlines() if line.strip().startswith("--")]
        # every option says what it is (help on its line or the next)
        assert all(
            len(line.split("  ")) > 1 or line.strip().endswith("]") or "=" in line
            for line in options
            if "-h, --help" not in line
        ), text
    with pytest.raises(SystemExit):
        main(["study", "--help"])
    assert "(default: 24)" in capsys.readouterr().out


def test_a_highway_run_shorter_than_its_warm_up_says_so(tmp_path, capsys):
    yaml = tmp_path / "hw.yaml"
    yaml.write_text(
        "kind: highway\nnetwork: {length_m: 1000.0, ramp_at_m: 400.0}\n"
        "jam_trigger: {enabled: false, position_m: 800.0}\n"
    )
    out = tmp_path / "hw"
    assert main(["run", str(yaml), "--duration", "60", "--out", str(out)]) == 0
    assert "no analysis window" in capsys.readouterr().err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["speed_std_mps"] is None and "warm-up" in metrics["warnings"][0]
    assert verify_run(out)[1] is None


def test_a_refused_directory_is_not_touched(tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / ".lock").write_text("my notes")
    (mine / "data.txt").write_text("x")
    assert main([*RUN, "--out", str(mine)]) == 2
    one_error_line(capsys, "holds 'data.txt', which is not part of a run")
    assert (mine / ".lock").read_text() == "my notes"
    assert sorted(p.name for p in mine.iterdir()) == [".lock", "data.txt"]
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "a.txt").write_text("")
    assert main([*RUN, "--out", str(notes)]) == 2
    capsys.readouterr()
    assert not (notes / ".lock").exists()  # no lock left in a directory that was refused
    run = tmp_path / "run"
    assert main([*RUN, "--out", str(run)]) == 0
    (run / "sumo" / "view.sumocfg").write_text("mine")
    capsys.readouterr()
    assert main([*RUN, "--out", str(run), "--force"]) == 2  # --force never deletes a user's file
    one_error_line(capsys, "holds 'sumo/view.sumocfg'")
    assert (run / "sumo" / "view.sumocfg").read_text() == "mine"


@pytest.mark.parametrize("kind", ["fifo", "device", "directory"])
def test_scenarios_that_are_not_regular_files(tmp_path, capsys, kind):
    import os

    path = {"fifo": tmp_path / "s.yaml", "device": "/dev/zero", "directory": tmp_path}[kind]
    if kind == "fifo":
        os.mkfifo(path)  # no writer: reading it would never end
    assert main(["run", str(path), "--out", str(tmp_path / "o")]) == 2
    one_error_line(capsys, "not a regular file")


def test_sigterm_writes_what_was_recorded(tmp_path):
    import signal
    import time

    out = tmp_path / "term"
    args = [
        "run",
        str(RING_YAML),
        "--duration",
        "3000",
        "--set",
        "failure.enabled=false",
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(
        [sys.executable, "-m", "hsc_cosim.cli", *args], cwd=ROOT, stderr=subprocess.PIPE, text=True
    )
    deadline = time.monotonic() + 60
    while not (out / "sumo" / "sumo.log").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)  # some steps recorded
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    info = json.loads((out / "run.json").read_text())
    assert info["ended_by"] == "interrupted" and info["steps"] > 10
    assert len(read_table(out, "ego")) == info["steps"]


def test_command_line_errors_are_one_line(capsys):
    def exit_status(argv: list[str]) -> int:
        try:
            return main(argv)
        except SystemExit as stop:  # argparse's own errors
            return stop.code

    for argv in (
        ["run", str(RING_YAML), "--seed", "abc"],
        ["run", str(RING_YAML), "--bogus"],
        ["study", str(RING_YAML), "--penetrations", "0.1"],
        ["nonsense"],
    ):
        assert exit_status(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("hsc-cosim: error:"), err


def test_set_errors_name_the_flag(capsys):
    for value, needle in (
        ("a.b.c.d.e=1", "--set a.b.c.d.e: not a key"),
        ("traffic.tau_s.x=1", "--set traffic.tau_s.x"),
        ("kind=highway", "--set kind: the kind of a scenario"),
    ):
        assert main([*RUN, "--set", value]) == 2
        one_error_line(capsys, needle)


def test_pedal_trace_values_are_checked(tmp_path, capsys):
    trace = tmp_path / "t.csv"
    args = [*RUN[:2], "--duration", "30", "--condition", "manual", "--out", str(tmp_path / "o")]
    head = "t_s,accelerator,brake\n"
    for text, needle in (
        (head + "0,True,0\n40,0.3,0\n", "non-numeric"),
        (head + "1,0.3,0\n40,0.3,0\n", "starts at 1 s"),
        (head + "0,0.3,0\n20,,0\n40,0.3,0\n", "line 3"),
    ):
        trace.write_text(text)
        assert main([*args, "--pedal-trace", str(trace)]) == 2
        one_error_line(capsys, needle)
