"""Every way a real port can fail ends in one line naming the device, the port and the likely cause,
a non-zero exit and no traceback, with nothing moved and no run file written: a missing device path,
permission denied, a port another program holds, a refused and a closed socket, a wrong baud rate,
the other device on the port (swapped ports), a device answering garbage.  Run against ptys, TCP and
swapped emulators through the command line (``survey``, ``stage``, ``check`` share one open path)."""

import os
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from sail_rig.cli import main
from sim_backends.esp301_emulator import Esp301Emulator
from sim_backends.link import PtyServer
from sim_backends.modbus_emulator import AzEmulator
from sim_backends.motion import MotionModel, SimClock
from sim_backends.nsp_emulator import NspEmulator

ROOT = Path(__file__).resolve().parents[1]
MISSING = "/dev/ttyUSB-sail-rig-none"


def rig_file(tmp_path, stage_port, sensor_port, stage_driver="esp301", stage_baud=19200, sensor_baud=115200,
             sensor_driver="ss330"):
    p = tmp_path / "rig.toml"
    sensor = (f'[sensor]\ndriver = "{sensor_driver}"\nport = "{sensor_port}"\nbaudrate = {sensor_baud}\n'
              'timeout_s = 0.2\nretries = 1\n')
    p.write_text(f'[stage]\ndriver = "{stage_driver}"\nport = "{stage_port}"\nbaudrate = {stage_baud}\n'
                 f'timeout_s = 0.1\nretries = 1\n{sensor}')
    return p


def one_line(capsys, rc, expect_rc=1):
    err = capsys.readouterr().err
    lines = [l for l in err.splitlines() if l.strip()]
    assert rc == expect_rc, err
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


class Garbage:
    """A device that answers every chunk with binary junk."""

    def on_bytes(self, data, reply):
        reply(b"\x8f\xa3\x17\xfe junk \xc1\r\n")

    def on_disconnect(self):
        pass


@pytest.fixture
def esp_pty():
    emu = Esp301Emulator(MotionModel(clock=SimClock()))
    with PtyServer(emu, baudrate=19200) as srv:
        yield emu, srv.url


@pytest.fixture
def nsp_pty():
    dev = NspEmulator(measurement_s=0.0)
    with PtyServer(dev, baudrate=115200) as srv:
        yield dev, srv.url


# ------------------------------------------------------------------ the stage's port
def test_missing_device_path(tmp_path, capsys, nsp_pty):
    cfg = rig_file(tmp_path, MISSING, nsp_pty[1])
    out = tmp_path / "run.h5"
    line = one_line(capsys, main(["survey", "--config", str(cfg), "--out", str(out)]))
    assert line == (f"sail-rig survey: stage (ESP301) on {MISSING}: cannot open (no such device: is it plugged in, "
                    "and is the path right?)")
    assert not out.exists()


def test_permission_denied(tmp_path, esp_pty, nsp_pty):
    """Run in a child process without the right to the port (as root: a user that is not root)."""
    import shutil
    import tempfile

    emu, url = esp_pty
    os.chmod(url, 0o600 if os.geteuid() == 0 else 0o000)
    readable = Path(tempfile.mkdtemp(prefix="sail-rig-perm-"))  # a folder the child may read
    os.chmod(readable, 0o755)
    cfg = rig_file(readable, url, nsp_pty[1])
    os.chmod(cfg, 0o644)
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: drop the rights, try, report
        try:
            os.close(r)
            if os.geteuid() == 0:
                os.setgid(65534)
                os.setuid(65534)
            import io
            import contextlib

            buf = io.StringIO()
            with contextlib.redirect_stderr(buf):
                rc = main(["stage", "--config", str(cfg), "status"])
            os.write(w, f"{rc}\n{buf.getvalue()}".encode())
        finally:
            os._exit(0)
    os.close(w)
    data = b""
    while chunk := os.read(r, 65536):
        data += chunk
    os.waitpid(pid, 0)
    shutil.rmtree(readable, ignore_errors=True)
    rc, err = data.decode().split("\n", 1)
    assert rc == "1" and err.count("\n") == 1 and "Traceback" not in err, err
    assert err.strip() == (f"sail-rig stage: stage (ESP301) on {url}: cannot open (permission denied: add the user "
                           "to the port's group (often `dialout`: sudo usermod -aG dialout $USER, then log in again))")


def test_port_held_by_another_program(tmp_path, capsys, esp_pty, nsp_pty):
    import serial

    emu, url = esp_pty
    holder = serial.Serial(url, exclusive=True)  # a terminal program, another sail-rig...
    try:
        cfg = rig_file(tmp_path, url, nsp_pty[1])
        line = one_line(capsys, main(["stage", "--config", str(cfg), "status"]))
        assert line == (f"sail-rig stage: stage (ESP301) on {url}: cannot open (busy: another program holds the "
                        "port locked (another sail-rig, a terminal program?))")
    finally:
        holder.close()


def test_check_lists_a_stage_that_cannot_open_and_still_checks_the_sensor(tmp_path, capsys, nsp_pty):
    cfg = rig_file(tmp_path, MISSING, nsp_pty[1])
    assert main(["check", "--config", str(cfg)]) == 1
    out = capsys.readouterr().out.splitlines()
    assert f"FAIL  stage port: stage (ESP301) on {MISSING}: cannot open (no such device" in out[1]
    assert any(l.startswith("ok    sensor capture:") for l in out)
    assert out[-1] == "not ready: 1 check failed"


def test_refused_socket(tmp_path, capsys, nsp_pty):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    url = f"socket://127.0.0.1:{port}"
    cfg = rig_file(tmp_path, url, nsp_pty[1])
    line = one_line(capsys, main(["stage", "--config", str(cfg), "status"]))
    assert line == (f"sail-rig stage: stage (ESP301) on {url}: cannot open (connection refused: nothing listens at "
                    "that address (emulator or gateway not running, wrong port number?))")


def test_socket_closed_by_the_other_end(tmp_path, capsys, nsp_pty):
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)

    def accept_and_close():
        conn, _ = srv.accept()
        conn.close()

    t = threading.Thread(target=accept_and_close, daemon=True)
    t.start()
    url = f"socket://127.0.0.1:{srv.getsockname()[1]}"
    cfg = rig_file(tmp_path, url, nsp_pty[1])
    out = tmp_path / "run.h5"
    line = one_line(capsys, main(["survey", "--config", str(cfg), "--out", str(out)]))
    srv.close()
    assert line.startswith(f"sail-rig survey: stage (ESP301) on {url}: ")
    assert "the other end closed the connection" in line
    assert not out.exists()


def test_wrong_baud_rate(tmp_path, capsys, esp_pty, nsp_pty):
    emu, url = esp_pty
    cfg = rig_file(tmp_path, url, nsp_pty[1], stage_baud=9600)
    line = one_line(capsys, main(["stage", "--config", str(cfg), "status"]))
    assert line == (f"sail-rig stage: stage (ESP301) on {url}: no reply to VE? within 0.1 s (2 tries) (an ESP301 "
                    "controller answers at 19200 baud (VE?: 'ESP301 Version 3.0.1 (sail-rig emulator)'), not at the "
                    "configured 9600: set stage.baudrate = 19200)")
    assert emu.received == [l for l in emu.received if "PA" not in l]


def test_swapped_ports(tmp_path, capsys, esp_pty, nsp_pty):
    emu, esp_url = esp_pty
    nsp, nsp_url = nsp_pty
    cfg = rig_file(tmp_path, nsp_url, esp_url)  # stage on the sensor's port and back
    out = tmp_path / "run.h5"
    line = one_line(capsys, main(["survey", "--config", str(cfg), "--out", str(out)]))
    assert line == (f"sail-rig survey: stage (ESP301) on {nsp_url}: no reply to VE? within 0.1 s (2 tries) (an SS-330 "
                    "sensor (NSP) answers at 115200 baud (PING: 'SS-330 sim (sail-rig NSP emulator)') here, not an "
                    "ESP301 controller: are the stage and sensor ports swapped?)")
    assert not out.exists()


def test_sensor_on_the_stage_port(tmp_path, capsys, esp_pty):
    emu, esp_url = esp_pty
    p = tmp_path / "rig.toml"
    p.write_text(f'[stage]\ndriver = "sim"\n[sensor]\ndriver = "ss330"\nport = "{esp_url}"\ntimeout_s = 0.2\n'
                 'retries = 1\n')
    line = one_line(capsys, main(["survey", "--config", str(p), "--out", str(tmp_path / "r.h5")]))
    assert line == (f"sail-rig survey: sensor (SS-330) on {esp_url}: no reply to PING (2 tries, 0.2 s each) (an ESP301 "
                    "controller answers at 19200 baud (VE?: 'ESP301 Version 3.0.1 (sail-rig emulator)') here, not an SS-330 sensor "
                    "(NSP): are the stage and sensor ports swapped?)")


def test_sensor_missing_and_the_table_never_moves(tmp_path, capsys, esp_pty):
    emu, url = esp_pty
    cfg = rig_file(tmp_path, url, MISSING)
    out = tmp_path / "run.h5"
    line = one_line(capsys, main(["survey", "--config", str(cfg), "--out", str(out)]))
    assert line == (f"sail-rig survey: sensor (SS-330) on {MISSING}: cannot open (no such device: is it plugged in, "
                    "and is the path right?)")
    assert not any("PA" in l or "1MO" in l.split(";") for l in emu.received)  # never moved, motors never on
    assert not out.exists()


def test_sensor_at_the_wrong_baud_rate(tmp_path, capsys, esp_pty, nsp_pty):
    cfg = rig_file(tmp_path, esp_pty[1], nsp_pty[1], sensor_baud=9600)
    line = one_line(capsys, main(["survey", "--config", str(cfg), "--out", str(tmp_path / "r.h5")]))
    assert line.startswith(f"sail-rig survey: sensor (SS-330) on {nsp_pty[1]}: no reply to PING")
    assert line.endswith("not at the configured 9600: set sensor.baudrate = 115200)")


def test_device_answering_garbage(tmp_path, capsys, nsp_pty):
    with PtyServer(Garbage()) as srv:
        cfg = rig_file(tmp_path, srv.url, nsp_pty[1])
        line = one_line(capsys, main(["stage", "--config", str(cfg), "status"]))
    assert line.startswith(f"sail-rig stage: stage (ESP301) on {srv.url}: garbled replies to VE? (wrong baud rate "
                           "(19200), or another kind of device?")


# ------------------------------------------------------------------ AZ drives
def test_modbus_refused_and_no_reply(tmp_path, capsys, esp_pty, nsp_pty):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    cfg = rig_file(tmp_path, f"tcp://127.0.0.1:{port}", nsp_pty[1], stage_driver="modbus")
    line = one_line(capsys, main(["stage", "--config", str(cfg), "status"]))
    assert line.startswith(f"sail-rig stage: stage (AZ Modbus) on tcp://127.0.0.1:{port}: cannot connect "
                           "(connection refused")
    cfg = rig_file(tmp_path, esp_pty[1], nsp_pty[1], stage_driver="modbus")  # the ESP301 where the drives should be
    line = one_line(capsys, main(["stage", "--config", str(cfg), "status"]))
    assert line.startswith(f"sail-rig stage: stage (AZ Modbus) on {esp_pty[1]}: station 1 does not answer (2 tries")
    assert "an ESP301 controller answers" in line and line.endswith("not Modbus RTU drives: is `stage.driver` right?)")


# ------------------------------------------------------------------ one line from a fresh process, and the window
def test_subprocess_one_line_no_traceback(tmp_path):
    cfg = rig_file(tmp_path, MISSING, MISSING)
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    for cmd in (["survey", "--config", str(cfg), "--out", str(tmp_path / "r.h5")], ["check", "--config", str(cfg)],
                ["gui", "--config", str(cfg)]):
        r = subprocess.run([sys.executable, "-m", "sail_rig", *cmd], cwd=ROOT, capture_output=True, text=True,
                           timeout=60, env=env)
        assert r.returncode != 0 and "Traceback" not in r.stderr, r.stderr
        if cmd[0] != "check":
            assert r.stderr.count("\n") == 1 and f"stage (ESP301) on {MISSING}: cannot open" in r.stderr, r.stderr
        else:
            assert "FAIL  stage port" in r.stdout and "FAIL  sensor port" in r.stdout
