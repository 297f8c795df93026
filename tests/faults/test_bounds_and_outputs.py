"""Unbounded reads, unbounded work and work lost at the end: each refused in one line, exit 2.

Every file navctl reads has a size bound or is streamed (a device that never ends, a 65 MiB
run.json, a steps.jsonl line of 5 MiB); a policy table's values are numbers, nothing else; a
search whose budget cannot hold its least work is refused before it starts; an output path is
checked before the work, and never replaces what is not navctl's; when the final write still
fails, the result lands elsewhere and the line says where.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from navctl.controller.commands.cli import main
from navctl.controller.inputs import LIMITS, MAX_STEP_LINE_BYTES
from navctl.controller.live.recording import read_steps
from navctl.controller.output import write_result

DATA = Path(__file__).resolve().parents[1] / "data"
NAVCTL = str(Path(sys.executable).with_name("navctl"))


def one_line(capsys, code: int, argv: list[str]) -> str:
    assert main(argv) == code
    _out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err and "internal error" not in err, err
    return lines[0]


@pytest.mark.parametrize("argv", [
    ["--strategy", "policy:/dev/zero"],
    ["simulate", "--strategy", "policy:/dev/zero", "--runs", "4"],
    ["config", "--show", "--strategy", "policy:/dev/zero"],
    ["optimize", "--start", "policy:/dev/zero", "--out", "p.json"],
    ["--config", "/dev/zero"],
])
def test_a_file_that_never_ends_is_refused_before_a_byte_is_read(capsys, argv):
    assert "not a regular file" in one_line(capsys, 2, argv)


def table(**changes) -> dict:
    base = {"format": "navctl-policy/1", "name": "t", "description": "",
            "axes": [{"feature": "alpha_deg", "edges": [0, 63, 180]}],
            "speed_fraction": [1, 0], "trained": {}}
    return base | changes


@pytest.mark.parametrize("text, says", [
    (json.dumps(table(axes=[{"feature": "alpha_deg", "edges": "0369"}])), "list of numbers"),
    (json.dumps(table(speed_fraction=["1", 0])), "must be numbers"),
    (json.dumps(table(speed_fraction=[True, 0])), "must be numbers"),
    (json.dumps(table(axes=[{"feature": "alpha_deg", "edges": [0, True, 180]}])),
     "must be numbers"),
    (json.dumps(table()).replace("63", "9" * 400), "finite numbers"),
    ('{"format": "navctl-policy/1", "axes": ' + "[" * 50_000 + "]" * 50_000 + "}",
     "nested too deeply"),
    (json.dumps(table()).replace("63", "NaN"), "not valid JSON"),
    (json.dumps(table(speed_fraction=[[1], [0]])), "must be numbers"),
])
def test_a_damaged_policy_table_is_one_line_naming_what_is_wrong(capsys, tmp_path, text, says):
    path = tmp_path / "bad.json"
    path.write_text(text)
    line = one_line(capsys, 2, ["simulate", "--strategy", f"policy:{path}", "--runs", "4"])
    assert says in line, line


def test_a_policy_table_over_its_bound_is_refused(capsys, tmp_path):
    path = tmp_path / "big.json"
    with open(path, "wb") as fh:
        fh.truncate(LIMITS["policy"] + 1)  # sparse: costs no disk
    assert "larger than 16 MiB" in one_line(capsys, 2, ["--strategy", f"policy:{path}"])


@pytest.fixture
def run_copy(tmp_path) -> Path:
    run = tmp_path / "run"
    shutil.copytree(DATA / "run_onoff", run)
    return run


def test_a_huge_run_json_is_refused_by_replay_and_the_view(capsys, run_copy):
    with open(run_copy / "run.json", "ab") as fh:
        fh.truncate(LIMITS["run.json"] + 1)
    assert "larger than 64 MiB" in one_line(capsys, 2, ["replay", str(run_copy)])
    assert "larger than 64 MiB" in one_line(capsys, 2, ["view", str(run_copy)])


def test_an_overlong_steps_line_is_skipped_in_bounded_pieces_and_the_rest_kept(run_copy):
    lines = (run_copy / "steps.jsonl").read_bytes().splitlines(keepends=True)
    with open(run_copy / "steps.jsonl", "wb") as fh:
        fh.writelines(lines[:10])
        fh.write(b'{"tick": 10, "junk": "' + b"x" * (MAX_STEP_LINE_BYTES + 10) + b'"}\n')
        fh.writelines(lines[11:])
    bad: list[int] = []
    steps = read_steps(run_copy, bad)
    assert bad == [11] and len(steps) == len(lines) - 1
    assert [s.tick for s in steps[9:11]] == [9, 11]


@pytest.mark.parametrize("key, value, says", [
    ("frame_shape", [100_000, 100_000], "frame_shape"),
    ("frame_shape", "abc", "frame_shape"),
    ("pixel_size_um", "abc", "pixel_size_um"),
    ("config", [], "config must be an object"),
])
def test_a_damaged_run_header_is_one_line_in_the_view_and_replay(capsys, run_copy, key, value,
                                                                 says):
    header = json.loads((run_copy / "run.json").read_text())
    if key == "frame_shape":
        header["start"]["frame_shape"] = value
    else:
        header[key] = value
    (run_copy / "run.json").write_text(json.dumps(header))
    assert says in one_line(capsys, 2, ["view", str(run_copy)])
    assert main(["replay", str(run_copy)]) == 2
    assert "Traceback" not in capsys.readouterr().err


def test_damaged_steps_are_skipped_by_the_view_not_fatal(capsys, run_copy, monkeypatch):
    lines = (run_copy / "steps.jsonl").read_text().splitlines()
    bad = [lines[0].replace('"x_px":', '"x_px":"abc","was":'),
           lines[1].replace('"tick":1,', '"tick":1,"frame_x0_px":Infinity,')]
    (run_copy / "steps.jsonl").write_text("\n".join(bad + lines[2:]) + "\n")
    from navctl.controller.offline.recorded import RecordedRun

    run = RecordedRun(run_copy)
    assert len(run) == len(lines) - 2 and run.steps[0].tick == 2


def test_an_optimize_budget_that_cannot_hold_the_least_search_is_refused_at_once(capsys):
    line = one_line(capsys, 2, ["optimize", "--runs", "10000000", "--budget-s", "1"])
    assert "--budget-s 1" in line and "at least" in line
    distances = [str(d) for d in range(3, 2003)]
    line = one_line(capsys, 2, ["optimize", "--distance", *distances, "--budget-s", "2"])
    assert "at least" in line and "2000 distance(s)" in line


@pytest.mark.parametrize("make, says", [
    (lambda tmp: "/proc/x.json", "cannot write"),
    (lambda tmp: "/nonexistent-dir/x.json", "does not exist"),
    (lambda tmp: "/dev/null", "not a regular file"),
    (lambda tmp: str(tmp), "a folder"),
    (lambda tmp: (tmp / "rig.toml").write_text("[loop]\n") and str(tmp / "rig.toml"),
     "not a navctl-policy/1 table"),
])
def test_optimize_checks_its_output_before_the_search(capsys, tmp_path, make, says):
    out = make(tmp_path)
    line = one_line(capsys, 2, ["optimize", "--out", out, "--runs", "4", "--budget-s", "1"])
    assert says in line, line
    if out.endswith("rig.toml"):
        assert Path(out).read_text() == "[loop]\n"  # left as it was


@pytest.mark.parametrize("argv", [
    ["calibrate", "propulsion", "--out", "/nonexistent-dir/cal.json"],
    ["calibrate", "propulsion", "--out", "/proc/cal.json"],
    ["calibrate", "orientation", str(DATA / "run_onoff"), "--out", "/nonexistent-dir/o.json"],
])
def test_a_calibration_checks_its_output_before_hours_at_the_rig(capsys, argv):
    line = one_line(capsys, 2, argv)
    assert "--out" in line


def test_a_calibration_never_replaces_a_file_that_is_not_one_without_force(capsys, tmp_path):
    notes = tmp_path / "notes.json"
    notes.write_text('{"mine": true}')
    argv = ["calibrate", "orientation", str(DATA / "run_onoff"), "--out", str(notes)]
    assert "--force" in one_line(capsys, 2, argv)
    assert notes.read_text() == '{"mine": true}'
    assert main([*argv, "--force", "--json"]) == 0
    assert json.loads(notes.read_text())["kind"] == "orientation"


def test_a_result_whose_file_can_no_longer_be_written_is_kept_and_said(capsys, tmp_path,
                                                                      monkeypatch):
    monkeypatch.chdir(tmp_path)
    gone = tmp_path / "gone" / "policy.json"  # its folder vanished during the search
    where = write_result(gone, "{}", "policy table")
    assert where.parent == tmp_path and where.read_text() == "{}"
    err = capsys.readouterr().err
    assert "could not write the policy table" in err and str(where) in err


@pytest.mark.parametrize("address, says", [
    ("", "give tcp://HOST:PORT"),
    ("local:²", "local:N needs a whole number"),
    (f"local:{(os.cpu_count() or 1) + 1}", "the cores of this machine"),
    ("local:0", "local:N needs a whole number"),
])
def test_a_scheduler_address_that_names_nothing_is_refused(capsys, address, says):
    assert says in one_line(capsys, 2, ["simulate", "--strategy", "onoff", "--runs", "4",
                                        "--scheduler", address])


def test_a_scheduler_that_answers_garbage_is_one_line(tmp_path):
    pytest.importorskip("distributed")
    with subprocess.Popen([sys.executable, "-c", (
            "import socket, os\n"
            "s = socket.socket(); s.bind(('127.0.0.1', 0)); s.listen(5)\n"
            "print(s.getsockname()[1], flush=True)\n"
            "while True:\n"
            "    c, _ = s.accept()\n"
            "    try: c.sendall(b'\\xff' * 64 + os.urandom(4096))\n"
            "    except OSError: pass\n")], stdout=subprocess.PIPE, text=True) as server:
        try:
            port = int(server.stdout.readline())  # type: ignore[union-attr]
            proc = subprocess.run([NAVCTL, "simulate", "--strategy", "onoff", "--runs", "4",
                                   "--scheduler", f"tcp://127.0.0.1:{port}"],
                                  capture_output=True, text=True, timeout=120, cwd=tmp_path)
        finally:
            server.kill()
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "not a Dask scheduler" in lines[0]


def test_the_summary_of_a_policy_run_names_no_alpha0(capsys):
    assert main(["--strategy", "policy:front-100um-w600", "--distance", "6"]) == 0
    row = next(line for line in capsys.readouterr().err.splitlines()
               if line.startswith("strategy"))
    assert "alpha0" not in row and "policy:front-100um-w600" in row


def test_a_micromanager_configuration_that_fails_to_load_exits_cleanly_every_time(tmp_path):
    """It used to end in 'FATAL: exception not rethrown' and SIGABRT 5 times in 14 after the
    one line: the core's callback thread was left to the interpreter's exit."""
    pytest.importorskip("pymmcore_plus")
    bad = tmp_path / "bad.cfg"
    bad.write_text("Property,Core,Initialize,1\n#py pyDevice,Cam,no.such.module,Foo\n")
    for _ in range(6):
        proc = subprocess.run([NAVCTL, "--strategy", "onoff", "--camera", f"mmcore:{bad}"],
                              capture_output=True, text=True, timeout=120, cwd=tmp_path)
        assert proc.returncode == 2, proc.stderr
        assert "FATAL" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
