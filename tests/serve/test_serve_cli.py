"""`img2prog serve` from the command line: bad input -> one line, exit 2; Ctrl-C -> exit 0."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from serve_helpers import TABLE, request

from img2prog.cli.main import main

ROOT = Path(__file__).resolve().parents[2]


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("img2prog serve: error: "), err
    return err[0]


def test_bad_inputs_are_one_line_exit_2(tmp_path, capsys):
    assert main(["serve", str(tmp_path / "missing")]) == 2
    assert "no such file or folder" in _one_error_line(capsys)
    assert main(["serve", str(tmp_path)]) == 2  # a folder without programs
    assert "no program.prog" in _one_error_line(capsys)
    bad = tmp_path / "bad.prog"
    bad.write_text(TABLE.replace("G=(2, 10, 12)", "G=(2, 10, 12"))
    assert main(["serve", str(bad)]) == 2
    assert f"{bad}:1:" in _one_error_line(capsys)
    assert main(["serve", "--port", "70000"]) == 2
    assert "0..65535" in _one_error_line(capsys)


def test_a_port_in_use_is_one_line_exit_2(capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert main(["serve", "--port", str(port)]) == 2
    assert "is in use" in _one_error_line(capsys)


def test_serves_until_ctrl_c_then_exits_0(tmp_path):
    prog = tmp_path / "table.prog"
    prog.write_text(TABLE)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-m", "img2prog.cli.main", "serve", str(prog), "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = proc.stdout.readline()
        assert "http://127.0.0.1:" in line, (line, proc.stderr.read() if proc.poll() is not None else "")
        url = line.split(" at ")[1].split()[0]
        session = json.loads(request(url + "api/session")[2])
        assert session["kind"] == "program" and session["programs"][0]["text"] == TABLE
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0
        err = proc.stderr.read()
        assert "Traceback" not in err and "stopped" in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()


@pytest.mark.parametrize("args", [["--help"]])
def test_help_names_the_options(args, capsys):
    with pytest.raises(SystemExit) as e:
        main(["serve", *args])
    out = capsys.readouterr().out
    assert e.value.code == 0 and "RESULT_DIR" in out and "--port" in out and "--host" in out
