"""mrd.config (declared schema, layered loading, one-line errors) and mrd.cli (exit codes, options).

Guards: every bad input names key, value, what is allowed and where it came from; sources are
tracked per key; a logged config (as_dict) rebuilds to an equal Config.
"""
from __future__ import annotations

import argparse
import io
import json
from pathlib import Path

import pytest

from mrd import cli
from mrd.config import ConfigError, Param, Schema

SCHEMA = Schema([
    Param("name", str, "rig", "", "run label"),
    Param("control.gain_K", float, 40.0, "1/s", "sliding-surface gain K", min=0.0, max=1000.0),
    Param("control.kappa", float, 1 / 3, "", "weight of the filtered law"),
    Param("bus.interface", str, "socketcan", "", "python-can interface",
          choices=("socketcan", "udp_multicast", "virtual")),
    Param("bus.channel", str, "vcan0", "", "bus channel"),
    Param("log.enabled", bool, True, "", "write an MCAP log"),
    Param("timing.period_us", int, 1000, "us", "control period", min=100, max=100_000),
], name="controller")


def write(tmp_path: Path, text: str, name: str = "c.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def err(fn, *a, **kw) -> str:
    with pytest.raises(ConfigError) as ei:
        fn(*a, **kw)
    msg = str(ei.value)
    assert "\n" not in msg, "errors are one line"
    return msg


# --- declaration ----------------------------------------------------------------------------------

def test_param_declaration_is_checked():
    with pytest.raises(ValueError, match="default"):
        Param("a.b", float, -1.0, "", "x", min=0.0)
    with pytest.raises(TypeError):
        Param("a.b", list, [], "", "x")
    with pytest.raises(ValueError, match="twice"):
        Schema([Param("a.b", int, 1, "", ""), Param("a.b", int, 2, "", "")], "x")
    with pytest.raises(ValueError, match="key and as a section"):
        Schema([Param("a", int, 1, "", ""), Param("a.b", int, 2, "", "")], "x")
    assert Param("a.b", float, 3, "", "").default == 3.0 and isinstance(Param("a.b", float, 3, "", "").default, float)


# --- loading and sources --------------------------------------------------------------------------

def test_defaults_file_env_set_layers_and_sources(tmp_path):
    p = write(tmp_path, 'name = "bench"\n[control]\ngain_K = 30\n[bus]\nchannel = "vcan1"\n')
    env = {"MRD_CONTROLLER__BUS__CHANNEL": "vcan2", "UNRELATED": "x", "MRD_PLANT__BUS__CHANNEL": "y"}
    cfg = SCHEMA.load(p, ["bus.interface=virtual", "control.kappa=1e-3"], env)
    assert cfg["control.gain_K"] == 30.0 and isinstance(cfg["control.gain_K"], float)
    assert cfg.source("control.gain_K") == f"file {p}"
    assert cfg["bus.channel"] == "vcan2" and cfg.source("bus.channel") == "env MRD_CONTROLLER__BUS__CHANNEL"
    assert cfg["bus.interface"] == "virtual" and cfg.source("bus.interface") == "--set"
    assert cfg["control.kappa"] == 1e-3
    assert cfg["timing.period_us"] == 1000 and cfg.source("timing.period_us") == "default"
    assert cfg["name"] == "bench"
    # --set beats env beats file
    assert SCHEMA.load(p, ["bus.channel=can0"], env)["bus.channel"] == "can0"
    assert cfg.section("control") == {"gain_K": 30.0, "kappa": 1e-3}


@pytest.mark.parametrize("text,value", [("true", True), ("0", False), ("YES", True), ("no", False),
                                        ("on", True), ("off", False), ("1", True), ("False", False)])
def test_bool_spellings(text, value):
    assert SCHEMA.load(overrides=[f"log.enabled={text}"])["log.enabled"] is value


def test_later_override_wins_and_with_overrides_is_pure():
    base = SCHEMA.load(overrides=["control.gain_K=10", "control.gain_K=20"])
    assert base["control.gain_K"] == 20.0
    what_if = base.with_overrides(["control.gain_K=5"], origin="what-if")
    assert what_if["control.gain_K"] == 5.0 and what_if.source("control.gain_K") == "what-if"
    assert base["control.gain_K"] == 20.0 and base.source("control.gain_K") == "--set"


def test_unknown_key_lookup_suggests():
    with pytest.raises(KeyError, match="control.gain_K"):
        SCHEMA.defaults()["control.gain_k"]


# --- every error path -----------------------------------------------------------------------------

def test_bad_type_in_file_names_key_value_allowed_and_line(tmp_path):
    p = write(tmp_path, '# comment\n[control]\nkappa = 0.5\ngain_K = "fast"\n')
    msg = err(SCHEMA.load, p)
    assert f"{p}:4" in msg and "control.gain_K" in msg and '"fast"' in msg
    assert "a number in [0.0, 1000.0] 1/s" in msg


def test_bool_is_not_a_number_and_int_is_not_float_for_int_keys(tmp_path):
    assert "not a number" in err(SCHEMA.load, write(tmp_path, "[control]\ngain_K = true\n"))
    assert "not an integer" in err(SCHEMA.load, write(tmp_path, "[timing]\nperiod_us = 1000.0\n"))
    assert "not true/false" in err(SCHEMA.load, write(tmp_path, "[log]\nenabled = 1\n"))


def test_out_of_range(tmp_path):
    msg = err(SCHEMA.load, write(tmp_path, "[timing]\nperiod_us = 50\n"))
    assert "timing.period_us = 50 is below the minimum" in msg and "[100, 100000] us" in msg
    msg = err(SCHEMA.load, overrides=["control.gain_K=1e4"])
    assert msg.startswith("--set: control.gain_K = 1e4 is above the maximum")


def test_bad_choice(tmp_path):
    msg = err(SCHEMA.load, write(tmp_path, '[bus]\ninterface = "kvaser"\n'))
    assert '"kvaser"' in msg and 'one of "socketcan", "udp_multicast", "virtual"' in msg


@pytest.mark.parametrize("item,expect", [
    ("control.gain_K=abc", "control.gain_K = abc is not a number"),
    ("control.gain_K=nan", "not a finite number"),
    ("control.gain_K=inf", "not a finite number"),
    ("timing.period_us=1.5", "is not an integer"),
    ("log.enabled=maybe", "is not a boolean"),
    ("control.gain_K", "expected KEY=VALUE"),
])
def test_bad_set_values(item, expect):
    msg = err(SCHEMA.load, overrides=[item])
    assert expect in msg and msg.startswith("--set")


def test_unknown_key_with_suggestion(tmp_path):
    msg = err(SCHEMA.load, write(tmp_path, "[control]\ngain_k = 3\n"))
    assert "unknown key 'control.gain_k'" in msg and "did you mean 'control.gain_K'?" in msg and ":2" in msg
    msg = err(SCHEMA.load, overrides=["contrl.gain_K=3"])
    assert "did you mean 'control.gain_K'?" in msg
    msg = err(SCHEMA.load, overrides=["zzz=3"])
    assert "--print-config" in msg


def test_unknown_section_with_suggestion(tmp_path):
    msg = err(SCHEMA.load, write(tmp_path, "[contrl]\ngain_K = 3\n"))
    assert "unknown section [contrl]" in msg and "did you mean [control]?" in msg and ":1" in msg
    msg = err(SCHEMA.load, write(tmp_path, "[qqqqqq]\nx = 3\n"))
    assert "known sections: [bus], [control], [log], [timing]" in msg


def test_section_and_key_confused(tmp_path):
    assert "is a section" in err(SCHEMA.load, write(tmp_path, "control = 3\n"))
    assert "is a table here" in err(SCHEMA.load, write(tmp_path, "[control.gain_K]\nx = 1\n"))


def test_bad_toml(tmp_path):
    msg = err(SCHEMA.load, write(tmp_path, "[control\ngain_K = 3\n"))
    assert "is not valid TOML" in msg and "line 1" in msg


def test_missing_unreadable_and_non_utf8_file(tmp_path):
    msg = err(SCHEMA.load, tmp_path / "nope.toml")
    assert "nope.toml not found" in msg and "--config" in msg
    assert "is a directory" in err(SCHEMA.load, tmp_path)
    p = tmp_path / "bin.toml"
    p.write_bytes(b"name = \"\xff\"\n")
    assert "not UTF-8" in err(SCHEMA.load, p)


def test_unknown_env_variable_under_prefix():
    msg = err(SCHEMA.load, env={"MRD_CONTROLLER__CONTROL__GAINK": "3"})
    assert "MRD_CONTROLLER__CONTROL__GAIN_K" in msg
    msg = err(SCHEMA.load, env={"MRD_CONTROLLER__CONTROL__GAIN_K": "x"})
    assert msg.startswith("env MRD_CONTROLLER__CONTROL__GAIN_K: control.gain_K = x")


# --- round trips ----------------------------------------------------------------------------------

def test_as_dict_is_json_and_round_trips():
    cfg = SCHEMA.load(overrides=["control.gain_K=12.5", "log.enabled=false", "bus.channel=can0"])
    d = json.loads(json.dumps(cfg.as_dict()))
    assert d["control"]["gain_K"] == 12.5 and d["log"]["enabled"] is False
    back = SCHEMA.load_dict(d, origin="log run.mcap")
    assert back == cfg and back.source("bus.channel") == "log run.mcap"
    assert Schema.from_dict is Schema.load_dict


def test_load_dict_validates_again():
    d = SCHEMA.defaults().as_dict()
    d["timing"]["period_us"] = 5
    assert "below the minimum" in err(SCHEMA.load_dict, d)
    d = SCHEMA.defaults().as_dict()
    d["control"]["old_key"] = 1
    assert "unknown key" in err(SCHEMA.load_dict, d)
    assert SCHEMA.load_dict(d, ignore_unknown=True) == SCHEMA.defaults()
    del d["control"]
    assert SCHEMA.load_dict(d, ignore_unknown=True).source("control.gain_K") == "default"


def test_toml_example_loads_to_the_defaults(tmp_path):
    text = SCHEMA.to_toml_example()
    assert "# sliding-surface gain K; a number in [0.0, 1000.0] 1/s" in text
    cfg = SCHEMA.load(write(tmp_path, text))
    assert cfg == SCHEMA.defaults() and cfg.source("name").startswith("file ")
    changed = SCHEMA.load(overrides=["control.gain_K=7"])
    assert SCHEMA.load(write(tmp_path, changed.to_toml(), "x.toml")) == changed


def test_format_table_lists_every_key_with_value_unit_source():
    table = SCHEMA.load(overrides=["control.gain_K=7"]).format_table()
    lines = table.splitlines()
    assert lines[0].split() == ["key", "value", "unit", "source", "description"]
    assert len(lines) == 2 + len(SCHEMA.params)
    row = next(line for line in lines if line.startswith("control.gain_K"))
    assert row.split()[:4] == ["control.gain_K", "7.0", "1/s", "--set"] and row.endswith("gain K")


# --- mrd.cli --------------------------------------------------------------------------------------

def _parse(argv):
    parser = cli.add_common_options(argparse.ArgumentParser(prog="mrd-test"))
    return parser.parse_args(argv)


def test_common_options_and_load_config(tmp_path):
    p = write(tmp_path, "[control]\ngain_K = 3\n")
    args = _parse(["--config", str(p), "--set", "bus.channel=can1", "--set", "log.enabled=0",
                   "--log-level", "DEBUG"])
    assert args.log_level == "debug" and args.print_config is None
    cfg = cli.load_config(args, SCHEMA, env={})
    assert cfg["control.gain_K"] == 3.0 and cfg["bus.channel"] == "can1" and cfg["log.enabled"] is False
    out = io.StringIO()
    assert not cli.print_config_if_asked(args, cfg, out)
    for fmt, needle in ((None, "--set"), ("json", '"gain_K": 3.0'), ("toml", "gain_K = 3.0")):
        a = _parse(["--print-config"] + ([fmt] if fmt else []))
        out = io.StringIO()
        assert cli.print_config_if_asked(a, cfg, out) and needle in out.getvalue()


def test_call_cli_exit_codes():
    def raiser(exc):
        def main(_argv):
            raise exc
        return main

    err_ = io.StringIO()
    assert cli.call_cli(raiser(ConfigError("--set: x = 1 is bad; allowed: y")), "mrd-x", [], err_) == 2
    assert err_.getvalue() == "mrd-x: error: --set: x = 1 is bad; allowed: y\n"

    class BusOpenError(cli.BusUnavailableError):
        pass

    err_ = io.StringIO()
    assert cli.call_cli(raiser(BusOpenError("cannot open vcan0: no such device")), "p", [], err_) == 3
    assert err_.getvalue() == "p: error: cannot open vcan0: no such device\n"
    err_ = io.StringIO()
    assert cli.call_cli(raiser(KeyboardInterrupt()), "p", [], err_) == 130 and err_.getvalue() == ""
    err_ = io.StringIO()
    assert cli.call_cli(raiser(ZeroDivisionError("boom")), "p", [], err_) == 1
    assert "Traceback" in err_.getvalue() and "ZeroDivisionError" in err_.getvalue()
    assert cli.call_cli(lambda argv: None, "p", []) == 0
    assert cli.call_cli(lambda argv: len(argv), "p", ["a", "b"]) == 2
    # argparse errors keep their own exit code 2 and message
    err_ = io.StringIO()
    assert cli.call_cli(lambda argv: _parse(["--set"]), "p", [], err_) == 2


def test_config_error_end_to_end_through_cli(tmp_path, capsys):
    p = write(tmp_path, "[control]\ngain_K = -4\n")

    def main(argv):
        args = _parse(argv)
        cli.load_config(args, SCHEMA, env={})
        return 0

    assert cli.call_cli(main, "mrd-controller", ["--config", str(p)]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("mrd-controller: error: file ")
    assert "control.gain_K = -4 is below the minimum" in lines[0]


def test_shutdown_signals_flags():
    import os
    import signal

    s = cli.ShutdownSignals().install()
    try:
        os.kill(os.getpid(), signal.SIGHUP)
        assert s.take_rotate() and not s.take_rotate() and not s.stop_requested
        os.kill(os.getpid(), signal.SIGTERM)
        assert s.stop_requested and s.stop_signal == signal.SIGTERM
    finally:
        s.restore()
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def test_run_cli_in_a_real_process():
    """The console-script path: one stderr line and exit 2 for a ConfigError, 0 for --help."""
    import subprocess
    import sys

    code = ("import argparse, sys\n"
            "from mrd import cli\n"
            "from tests.test_config import SCHEMA\n"
            "def _main(argv):\n"
            "    args = cli.add_common_options(argparse.ArgumentParser(prog='mrd-x')).parse_args(argv)\n"
            "    cli.load_config(args, SCHEMA, env={})\n"
            "    return 0\n"
            "cli.run_cli(_main, 'mrd-x', sys.argv[1:])\n")
    root = Path(__file__).resolve().parent.parent
    r = subprocess.run([sys.executable, "-c", code, "--set", "bus.interface=can"], capture_output=True,
                       text=True, cwd=root, timeout=30)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.splitlines() == ['mrd-x: error: --set: bus.interface = can is not an allowed choice; '
                                     'allowed: one of "socketcan", "udp_multicast", "virtual"']
    r = subprocess.run([sys.executable, "-c", code, "--help"], capture_output=True, text=True, cwd=root,
                       timeout=30)
    assert r.returncode == 0 and "--print-config" in r.stdout
