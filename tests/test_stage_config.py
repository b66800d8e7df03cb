"""Rig configuration: the minimum file, the full file, and errors with key names and lines."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sail_rig.rig import make_stage
from drivers.azmodbus import AzModbusStage
from drivers.esp301 import Esp301Stage
from sail_rig.cli import UserError
from sail_rig.config import ConfigError, StageConfig, parse_config
from sim_backends.sim_stage import MockStage, SimStage

ROOT = Path(__file__).resolve().parents[1]

MINIMUM = """\
[stage]
driver = "esp301"          # "esp301", "modbus" or "sim"
port = "/dev/ttyUSB0"      # a device path or a pyserial URL (socket://host:port)
baudrate = 19200
[sensor]
driver = "ss330"           # "ss330" or "sim"
port = "/dev/ttyUSB1"
baudrate = 115200
address = 0x39             # NSP address of the sensor; host_address = 0x11
"""

FULL = """\
[stage]
driver = "modbus"
port = "tcp://10.0.0.5:502"
baudrate = 115200
timeout_s = 0.25
retries = 3
parity = "E"
timeout_margin_s = 2.0
[stage.axes.X]
number = 4
lo_deg = -90.0
hi_deg = 90
velocity_deg_s = 15.0
steps_per_deg = 500
[stage.axes.Z]
settle_s = 0.1
[sensor]
driver = "sim"
timeout_s = 1.5
[sim]
seed = 7
velocity_deg_s = 90
"""


def test_minimum_file_works():
    cfg = parse_config(MINIMUM, "rig.toml")
    s = cfg.stage
    assert (s.driver, s.port, s.baudrate) == ("esp301", "/dev/ttyUSB0", 19200)
    assert [a.name for a in s.axes] == ["X", "Y", "Z"] and [a.number for a in s.axes] == [1, 2, 3]
    assert s.timeout_s > 0 and s.retries >= 0
    se = cfg.sensor
    assert (se.driver, se.port, se.baudrate, se.address, se.host_address) == ("ss330", "/dev/ttyUSB1", 115200, 0x39, 0x11)


def test_full_file():
    cfg = parse_config(FULL)
    s = cfg.stage
    assert (s.driver, s.timeout_s, s.retries, s.parity) == ("modbus", 0.25, 3, "E")
    x, y, z = s.axes
    assert (x.number, x.lo_deg, x.hi_deg, x.velocity_deg_s, x.steps_per_deg) == (4, -90, 90, 15, 500)
    assert isinstance(x.hi_deg, float)
    assert y == StageConfig().axes[1]
    assert z.settle_s == 0.1
    assert cfg.sensor.timeout_s == 1.5 and cfg.sim.seed == 7 and cfg.sim.velocity_deg_s == 90.0
    assert cfg.sim.acceleration_deg_s2 is None


def test_sim_section_sets_seed_and_speeds():
    cfg = parse_config(FULL.replace('driver = "modbus"', 'driver = "sim"'))
    st = make_stage(cfg)
    assert isinstance(st, SimStage)
    assert [ax.params.velocity_deg_s for ax in st.model.axes] == [90.0] * 3
    assert st.model.axes[2].params.settle_s == 0.1
    sa, sb = make_stage(cfg), make_stage(cfg)
    sa.enable(), sb.enable()
    a, b = sa.move([1, 2, 3]), sb.move([1, 2, 3])
    a.wait(10), b.wait(10)
    np.testing.assert_array_equal(a.actual_deg, b.actual_deg)  # same seed, same noise


@pytest.mark.parametrize("text,key,line", [
    (MINIMUM + "speed = 3\n", "sensor.speed", 10),
    (MINIMUM.replace("baudrate = 19200", "baudrate = \"fast\""), "stage.baudrate", 4),
    (MINIMUM.replace("baudrate = 19200", "baudrate = 19200.5"), "stage.baudrate", 4),
    (MINIMUM.replace('port = "/dev/ttyUSB0"      # a device path or a pyserial URL (socket://host:port)\n', ""),
     "stage.port", 1),
    (MINIMUM.replace('port = "/dev/ttyUSB1"\n', ""), "sensor.port", 5),
    (FULL.replace("velocity_deg_s = 15.0", "velocity_deg_s = true"), "stage.axes.X.velocity_deg_s", 13),
    (FULL.replace("settle_s = 0.1", "setle_s = 0.1"), "stage.axes.Z.setle_s", 16),
    (FULL.replace("[stage.axes.Z]", "[stage.axes.W]"), "stage.axes.W", 15),
    (FULL.replace('driver = "modbus"', 'driver = "esp300"'), "stage.driver", 2),
    (MINIMUM + "[lamp]\non = true\n", "lamp", 10),
    (MINIMUM + "[sim]\nvelocity_deg_s = \"x\"\n", "sim.velocity_deg_s", 11),
])
def test_errors_name_key_and_line(text, key, line):
    with pytest.raises(ConfigError) as ei:
        parse_config(text, "rig.toml")
    e = ei.value
    assert isinstance(e, UserError)
    assert (e.key, e.line) == (key, line), str(e)
    assert key in str(e) and f"line {line}" in str(e)


def test_toml_syntax_error_has_line():
    with pytest.raises(ConfigError) as ei:
        parse_config(MINIMUM + "oops = \n", "rig.toml")
    assert ei.value.line == 10


def test_factory_switch():
    assert isinstance(make_stage(StageConfig(driver="sim")), SimStage)
    assert isinstance(make_stage(StageConfig(driver="mock")), MockStage)
    with pytest.raises(ValueError):
        make_stage(StageConfig(driver="nope"))


def test_factory_real_drivers(tmp_path):
    from sim_backends.esp301_emulator import Esp301Emulator
    from sim_backends.link import TcpServer
    from sim_backends.modbus_emulator import AzEmulator

    with TcpServer(Esp301Emulator()) as srv:
        st = make_stage(StageConfig(driver="esp301", port=srv.url, timeout_s=0.2))
        assert isinstance(st, Esp301Stage)
        st.close()
    with AzEmulator().start("tcp") as emu:
        st = make_stage(StageConfig(driver="modbus", port=emu.url, timeout_s=0.2))
        assert isinstance(st, AzModbusStage)
        st.close()


def test_cli_reports_config_error_without_traceback(tmp_path):
    p = tmp_path / "rig.toml"
    p.write_text(MINIMUM.replace("baudrate = 19200", "baudrate = [1]"))
    r = subprocess.run([sys.executable, "-m", "sail_rig", "stage", "--config", str(p), "status"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "stage.baudrate" in r.stderr and "line 4" in r.stderr and "Traceback" not in r.stderr


# ------------------------------------------------------------------ no silent simulated rig
@pytest.mark.parametrize("text,key,line", [
    ("", "stage.driver", None),  # an empty file names the first key it lacks
    ("# nothing but a comment\n", "stage.driver", None),
    ('[stage]\nport = "/dev/ttyUSB0"\n[sensor]\ndriver = "ss330"\nport = "/dev/ttyUSB1"\n', "stage.driver", 1),
    ('[stage]\ndriver = "esp301"\nport = "/dev/ttyUSB0"\n[sensor]\nport = "/dev/ttyUSB1"\n', "sensor.driver", 4),
    ('[stage]\ndriver = "esp301"\nport = "/dev/ttyUSB0"\n', "sensor.driver", None),
])
def test_a_rig_file_must_name_its_drivers(text, key, line):
    with pytest.raises(ConfigError) as ei:
        parse_config(text, "rig.toml")
    assert (ei.value.key, ei.value.line) == (key, line), str(ei.value)
    assert key in str(ei.value) and "missing" in str(ei.value) and '"sim"' in str(ei.value)


def test_the_simulated_rig_only_when_named():
    cfg = parse_config('[stage]\ndriver = "sim"\n[sensor]\ndriver = "sim"\n')
    assert (cfg.stage.driver, cfg.sensor.driver) == ("sim", "sim")


def test_cli_empty_config_is_an_error_naming_the_key(tmp_path):
    p = tmp_path / "rig.toml"
    p.write_text("")
    out = tmp_path / "run.h5"
    r = subprocess.run([sys.executable, "-m", "sail_rig", "survey", "--config", str(p), "--out", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "stage.driver" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()  # nothing recorded, no plausible simulated run


# ------------------------------------------------------------------ physical sanity
AXIS = '[stage]\ndriver = "sim"\n[stage.axes.Y]\n{body}\n[sensor]\ndriver = "sim"\n'


@pytest.mark.parametrize("body,key,line,words", [
    ("hi_deg = 200.0", "stage.axes.Y.hi_deg", 4, "travel"),
    ("lo_deg = -181.0", "stage.axes.Y.lo_deg", 4, "travel"),
    ("travel_hi_deg = 90.0", "stage.axes.Y.hi_deg", 3, "travel"),  # the default limit 180 is now beyond it
    ("settle_s = -0.1", "stage.axes.Y.settle_s", 4, ">= 0"),
    ("velocity_deg_s = 0.0", "stage.axes.Y.velocity_deg_s", 4, "> 0"),
    ("velocity_deg_s = 500.0", "stage.axes.Y.velocity_deg_s", 4, "maximum 360"),
    ("acceleration_deg_s2 = -5.0", "stage.axes.Y.acceleration_deg_s2", 4, "> 0"),
    ("acceleration_deg_s2 = 5000.0", "stage.axes.Y.acceleration_deg_s2", 4, "maximum 3600"),
    ("max_velocity_deg_s = 10.0", "stage.axes.Y.velocity_deg_s", 3, "maximum 10"),
])
def test_physical_sanity_names_key_and_line(body, key, line, words):
    with pytest.raises(ConfigError) as ei:
        parse_config(AXIS.format(body=body), "rig.toml")
    assert (ei.value.key, ei.value.line) == (key, line), str(ei.value)
    assert words in str(ei.value)


def test_sanity_accepts_a_wider_stage_and_a_faster_one():
    cfg = parse_config(AXIS.format(body="travel_lo_deg = -360.0\ntravel_hi_deg = 360.0\nhi_deg = 300.0\n"
                                        "max_velocity_deg_s = 720.0\nvelocity_deg_s = 600.0"))
    y = cfg.stage.axes[1]
    assert (y.hi_deg, y.velocity_deg_s) == (300.0, 600.0)


def test_sim_speeds_are_checked_against_the_maximum():
    with pytest.raises(ConfigError) as ei:
        parse_config('[stage]\ndriver = "sim"\n[sensor]\ndriver = "sim"\n[sim]\nvelocity_deg_s = 1000\n', "r.toml")
    assert ei.value.key == "sim.velocity_deg_s" and ei.value.line == 6


# ------------------------------------------------------------------ the simulated unit ([sim])
SIM_UNIT = """\
[stage]
driver = "sim"
[sensor]
driver = "sim"
[sim]
unit_seed = 12
lamp_radius_deg = 0.3
read_noise_counts = 20
electrons_per_count = inf
[sim.tolerances]
n_glass = 1e-4
w_rel = 0.01
slit_width_rel = 0.0
"""


def test_sim_unit_keys():
    s = parse_config(SIM_UNIT, "rig.toml").sim
    assert (s.unit_seed, s.paper_model, s.lamp_radius_deg, s.read_noise_counts, s.sigma_g) == (12, False, 0.3, 20.0, None)
    assert s.electrons_per_count == float("inf")
    assert s.tolerances == {"n_glass": 1e-4, "w_rel": 0.01, "slit_width_rel": 0.0}
    assert parse_config(AXIS.format(body="")).sim.tolerances == {}  # none: the defaults


@pytest.mark.parametrize("old,new,key,line,words", [
    ("w_rel = 0.01", "w_rel = 1.5", "sim.tolerances.w_rel", 12, "below 1"),
    ("w_rel = 0.01", "w_rel = -0.01", "sim.tolerances.w_rel", 12, ">= 0"),
    ("w_rel = 0.01", "wrel = 0.01", "sim.tolerances.wrel", 12, "unknown tolerance"),
    ("w_rel = 0.01", "w_rel = \"2 %\"", "sim.tolerances.w_rel", 12, "finite number"),
    ("w_rel = 0.01", "lamp_radius_deg = 0.3", "sim.tolerances.lamp_radius_deg", 12, "sim.lamp_radius_deg"),
    ("slit_width_rel = 0.0", "slit_width_rel = 0.6", "sim.tolerances.slit_width_rel", 13, "below 0.5"),
    ("unit_seed = 12\n", "", "sim.tolerances", 9, "sim.unit_seed"),
    ("unit_seed = 12", "unit_seed = 1.5", "sim.unit_seed", 6, "integer"),
    ("unit_seed = 12", "unit_seed = -3", "sim.unit_seed", 6, "at least 0 and at most 4294967295"),
    ("lamp_radius_deg = 0.3", "lamp_radius_deg = 0", "sim.lamp_radius_deg", 7, "above 0 and at most 5"),
    ("read_noise_counts = 20", "read_noise_counts = -1", "sim.read_noise_counts", 8, "at least 0 and at most 4095"),
    ("electrons_per_count = inf", "electrons_per_count = 0", "sim.electrons_per_count", 9, "above 0"),
    ("read_noise_counts = 20", "sigma_g = 0.01", "sim.electrons_per_count", 9, "not both"),
    ("read_noise_counts = 20\nelectrons_per_count = inf", "sigma_g = 1.5", "sim.sigma_g", 8, "above 0 and at most 1"),
    ("lamp_radius_deg = 0.3", "paper_model = 1", "sim.paper_model", 7, "true or false"),
    ("lamp_radius_deg = 0.3", "settle_s = nan", "sim.settle_s", 7, "at least 0 and at most 600 s"),  # NaN passed "< 0"
    ("lamp_radius_deg = 0.3", "seed = -1", "sim.seed", 7, "from 0 to 4294967295"),
    ("[sim.tolerances]\nn_glass = 1e-4\nw_rel = 0.01\nslit_width_rel = 0.0\n", "tolerances = 3\n", "sim.tolerances",
     10, "table"),
])
def test_sim_unit_errors_name_key_and_line(old, new, key, line, words):
    text = SIM_UNIT.replace(old, new)
    assert text != SIM_UNIT
    with pytest.raises(ConfigError) as ei:
        parse_config(text, "rig.toml")
    assert (ei.value.key, ei.value.line) == (key, line), str(ei.value)
    assert words in str(ei.value) and f"line {line}" in str(ei.value)
