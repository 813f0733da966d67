"""The appliance configuration: defaults, file, flags; every error names the key."""

import pytest

from appliance.cli.main import main
from appliance.config import OPTIONS, load_config
from appliance.core.errors import ConfigError


def write(tmp_path, text):
    f = tmp_path / "boomstate.toml"
    f.write_text(text)
    return f


def test_defaults_file_and_flags_in_that_order(tmp_path):
    f = write(tmp_path, '[loop]\nreorder_ms = 2\n[observer]\nkind = "pf"\n')
    cfg = load_config(f, {"observer.particles": 2048})
    assert cfg.loop.reorder_ms == 2.0 and cfg.observer.kind == "pf"
    assert cfg.observer.particles == 2048 and cfg.input.udp == "127.0.0.1:9870"


def test_a_can_input_replaces_the_default_udp_one(tmp_path):
    cfg = load_config(None, {"input.can": "virtual:x"})
    assert cfg.input.udp == "" and cfg.input.can == "virtual:x"
    with pytest.raises(ConfigError, match="both set"):
        load_config(write(tmp_path, '[input]\nudp = "1.2.3.4:5"\ncan = "virtual:x"\n'))


@pytest.mark.parametrize("text, named", [
    ("[inputs]\nudp = ''\n", "unknown section \\[inputs\\]"),
    ("[input]\nudpp = ''\n", "\\[input\\] udpp: unknown key"),
    ("[input]\nudp = 5\n", "\\[input\\] udp: must be str"),
    ("[input]\nudp = 'nohost'\n", "\\[input\\] udp: must be HOST:PORT"),
    ("[input]\nudp = 'h:70000'\n", "\\[input\\] udp: must be HOST:PORT"),
    ("[input]\ncan = 'socketcan'\n", "\\[input\\] can: must be INTERFACE:CHANNEL"),
    ("[input]\nudp_allow = '1.2.3.4'\n", "udp_allow: must be a list"),
    ("[input]\nudp_allow = ['10.0.0.7', 'crane-1']\n",
     "\\[input\\] udp_allow: 'crane-1' is not an IP address or network"),
    ("[observer]\nkind = 'ekf'\n", "\\[observer\\] kind: must be one of ukf, pf"),
    ("[observer]\nparticles = 3\n", "\\[observer\\] particles: must be in"),
    ("[observer]\nparticles = 1024.5\n", "\\[observer\\] particles: must be int"),
    ("[observer]\nsensors = 'gyro3'\n", "\\[observer\\] sensors: unknown sensor 'gyro3'"),
    ("[loop]\nreorder_ms = -1\n", "\\[loop\\] reorder_ms: must be in"),
    ("[loop]\nmax_gap_s = nan\n", "\\[loop\\] max_gap_s: must be in"),
    ("[record]\nfsync = 1\n", "\\[record\\] fsync: must be bool"),
    ("[record]\nflush_s = 0\n", "\\[record\\] flush_s: must be in"),
    ("loop = 3\n", "'loop' must be a \\[section\\] table"),
    ("[loop\n", "not valid TOML"),
])
def test_each_bad_key_type_and_range_names_the_key(tmp_path, text, named):
    with pytest.raises(ConfigError, match=named):
        load_config(write(tmp_path, text))


def test_every_option_has_a_flag_and_a_default_that_validates():
    cfg = load_config()
    for section, key, *_ in OPTIONS:
        assert f"{section}.{key}" in cfg.values


def test_run_with_a_bad_config_exits_2_and_names_the_key(tmp_path, capsys):
    f = write(tmp_path, "[loop]\nreorder_ms = 'soon'\n")
    assert main(["run", "--config", str(f)]) == 2
    err = capsys.readouterr().err
    assert "[loop] reorder_ms" in err and "must be float" in err


def test_a_bad_flag_value_exits_2(capsys):
    assert main(["run", "--loop-max-gap-s", "soon"]) == 2
    assert "--loop-max-gap-s" in capsys.readouterr().err
