"""uam-measure-vehicles and its shipped output, uam/data/vehicle_types.json: the file's schema, the
command line's refusals, and (where BlueSky is installed: the ``bluesky`` extra) a real flight of
one type that must reproduce the shipped numbers."""

import importlib.util
import json
import math
import os
import re
import subprocess
import sys
from datetime import date
from pathlib import Path

import numpy as np
import pytest

import uam
from uam_baselines.integrations.bluesky_types import (
    BLUESKY_VERSION,
    DEFAULT_TYPES,
    MeasureConfig,
    MeasurementError,
    check_type_name,
    markdown_table,
    slope_10_90,
)
from uam_scripts.measure_vehicles import main

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = Path(uam.__file__).resolve().parent / "data" / "vehicle_types.json"
HAVE_BLUESKY = importlib.util.find_spec("bluesky") is not None
NUMBERS = ("v_min", "v_max", "accel", "decel")


def shipped() -> dict:
    return json.loads(SHIPPED.read_text())


def positive_finite(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0


# -- the shipped file ------------------------------------------------------------------------


def test_shipped_file_has_the_schema():
    doc = shipped()
    assert doc["bluesky_version"] == BLUESKY_VERSION
    assert doc["altitude_ft"] == 1000 and doc["dt"] == 0.05
    assert doc["source"] == (
        f"BlueSky {BLUESKY_VERSION}, measured by uam-measure-vehicles (scripts/uam_scripts/measure_vehicles.py) "
        "at 1000 ft, DT 0.05 s"
    )
    date.fromisoformat(doc["measured"])
    assert doc["command"].split()[0] == "uam-measure-vehicles"
    assert list(doc["types"]) == list(DEFAULT_TYPES)
    for name, e in doc["types"].items():
        for k in NUMBERS:
            assert positive_finite(e[k]), (name, k, e[k])
        assert e["v_min"] < e["v_max"], name
        assert isinstance(e["performance_model"], str) and e["performance_model"], name
        assert isinstance(e["span_source"], str) and e["span_source"], name
        assert isinstance(e["notes"], str), name
        assert e["flown_as"] == name, f"{name} was flown as {e['flown_as']}"
        if e["span"] is None:
            assert e["span_source"].startswith("none:") and "span is null" in e["notes"], name
        else:
            assert positive_finite(e["span"]) and e["span_source"].endswith("wing.span"), name
        if not e["v_min_clamped"]:
            assert "not a limit" in e["notes"], name


def test_shipped_file_says_what_bluesky_does():
    """The facts the presets rest on (docs/vehicles.md): fixed-wing types are clamped at both ends,
    far above the paper's 30 m/s; the rotorcraft fly the slowest command; none has a 90 m/s floor."""
    t = shipped()["types"]
    for name in ("C550", "A320", "B744"):
        assert t[name]["kind"] == "fixed-wing" and t[name]["v_min_clamped"] and t[name]["v_max_clamped"]
        assert 60 < t[name]["v_min"] < 75, name
    for name in ("EC35", "AMZN"):
        assert t[name]["kind"] == "rotor" and t[name]["span"] is None and not t[name]["v_min_clamped"]
    assert t["EC35"]["v_max"] == pytest.approx(71.95) and t["AMZN"]["v_max"] == pytest.approx(44.0)


def test_shipped_file_is_package_data():
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    py = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "data/*.json" in py["tool"]["setuptools"]["package-data"]["uam"]
    assert py["project"]["scripts"]["uam-measure-vehicles"] == "uam_scripts.measure_vehicles:main"
    assert py["project"]["optional-dependencies"]["bluesky"][0] == f"bluesky-simulator=={BLUESKY_VERSION}"


def test_module_imports_without_bluesky():
    code = (
        "import sys, uam_baselines.integrations.bluesky_types, uam_scripts.measure_vehicles; "
        "sys.exit(1 if 'bluesky' in sys.modules or 'openap' in sys.modules else 0)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


# -- the pieces ------------------------------------------------------------------------------


def test_slope_10_90_reads_a_ramp_both_ways():
    t = np.arange(0, 10, 0.05)
    up = np.clip(50 + 1.5 * t, None, 60)
    assert slope_10_90(t, up) == pytest.approx(1.5)
    assert slope_10_90(t, 120 - up) == pytest.approx(1.5)
    with pytest.raises(MeasurementError, match="no speed change"):
        slope_10_90(t, np.full_like(t, 50.0))
    with pytest.raises(MeasurementError, match="monotonically"):
        slope_10_90([0, 1, 2, 3], [50, 55, 52, 60])


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"altitude_ft": 50}, r"MeasureConfig.altitude_ft must be a number in \(75, 40000\] ft"),
        ({"altitude_ft": float("nan")}, "MeasureConfig.altitude_ft"),
        ({"dt": 0}, r"MeasureConfig.dt must be a number in \(0, 1\] s"),
        ({"slow_kt": 1}, "Mach number"),
        ({"fast_kt": 4}, "MeasureConfig.fast_kt must be a number > slow_kt"),
    ],
)
def test_config_refuses_bad_values(kw, match):
    with pytest.raises(ValueError, match=match):
        MeasureConfig(**kw)


def test_markdown_table_of_the_shipped_file():
    lines = markdown_table(shipped()).splitlines()
    assert len(lines) == 2 + len(DEFAULT_TYPES) and lines[0].startswith("| type | kind | model | v_min [m/s]")
    assert lines[2].startswith("| EC35 | rotor | OpenAP | 2.6 (commanded) | 72.0 | 3.50 | 3.50 | n/a |")


def test_type_names():
    assert check_type_name(" ec35 ") == "EC35"
    for bad in ("", "E", "EC-35", "TOOLONGNAME", "A3 20"):
        with pytest.raises(ValueError, match="2-8 letters or digits"):
            check_type_name(bad)


# -- the command line ------------------------------------------------------------------------


def refused(capsys, *argv: str) -> str:
    with pytest.raises(SystemExit) as e:
        main(list(argv))
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


@pytest.mark.parametrize("name", ["ec-35", "E", "NINECHARS"])
def test_cli_refuses_a_malformed_type(capsys, name):
    err = refused(capsys, "--types", name)
    assert "argument --types" in err and "2-8 letters or digits, e.g. EC35" in err


def test_cli_refuses_a_type_bluesky_would_replace(capsys, tmp_path):
    err = refused(capsys, "--types", "EC35", "PC12", "--out", str(tmp_path / "v.json"))
    if HAVE_BLUESKY:
        assert "--types: PC12 not modelled by BlueSky" in err and "B744" in err and "--allow-replaced" in err
        assert re.search(r"one of: .*\bA320\b.*\bEC35\b", err)
    else:
        assert "needs BlueSky: pip install 'uam-merge[bluesky]'" in err
    assert not (tmp_path / "v.json").exists()


@pytest.mark.parametrize(
    "argv, match",
    [
        (["--altitude-ft", "50"], r"--altitude-ft must be a number in \(75, 40000\] ft"),
        (["--altitude-ft", "50000"], r"--altitude-ft must be a number in \(75, 40000\] ft"),
        (["--altitude-ft", "abc"], "argument --altitude-ft: must be a number; got 'abc'"),
        (["--altitude-ft", "inf"], "argument --altitude-ft: must be a finite number"),
        (["--alt", "1000"], "unrecognized arguments: --alt"),  # no abbreviations
        (["--dt", "2"], r"--dt must be a number in \(0, 1\] s"),
        (["--types", "EC35", "ec35"], "--types: each type once"),
        (["--types"], "argument --types: expected at least one argument"),
    ],
)
def test_cli_refuses_bad_values(capsys, argv, match):
    assert re.search(match, refused(capsys, *argv))


def test_cli_refuses_a_folder_as_out(capsys, tmp_path):
    assert "--out must be a file" in refused(capsys, "--out", str(tmp_path))


# -- a real flight ---------------------------------------------------------------------------


def test_measuring_ec35_reproduces_the_shipped_file(tmp_path):
    """EC35 through BlueSky (about 20-40 s, most of it BlueSky loading its navigation data), and a
    type BlueSky replaces, in one run: BlueSky works in a temporary folder (no ~/bluesky, nothing in
    the current folder), and EC35 matches the shipped entry."""
    pytest.importorskip("bluesky")
    home, cwd = tmp_path / "home", tmp_path / "cwd"
    home.mkdir()
    cwd.mkdir()
    out = tmp_path / "v.json"
    env = {**os.environ, "HOME": str(home)}  # BlueSky makes ~/bluesky when it is given no work folder
    r = subprocess.run(
        [sys.executable, "-m", "uam_scripts.measure_vehicles", "--types", "ec35", "PC12", "--allow-replaced"]
        + ["--out", str(out)],
        capture_output=True,
        text=True,
        timeout=180,
        cwd=cwd,
        env=env,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    # (HOME is not left empty: matplotlib, which BlueSky imports, makes ~/.config/matplotlib)
    assert not (home / "bluesky").exists() and list(cwd.iterdir()) == []
    assert "| EC35 | rotor |" in r.stdout and "[2/2] PC12: done" in r.stderr
    doc = json.loads(out.read_text())
    assert doc["command"] == "uam-measure-vehicles --types ec35 PC12 --allow-replaced --out " + str(out)
    got, want = doc["types"]["EC35"], shipped()["types"]["EC35"]
    for k in NUMBERS:
        assert got[k] == pytest.approx(want[k], rel=1e-3, abs=1e-3), k
    for k in ("performance_model", "kind", "flown_as", "span", "span_source", "v_min_clamped", "v_max_clamped"):
        assert got[k] == want[k], k
    pc12 = doc["types"]["PC12"]
    assert pc12["flown_as"] == "B744" and "BlueSky flies PC12 as a B744" in pc12["notes"]
    assert pc12["v_max"] == pytest.approx(shipped()["types"]["B744"]["v_max"], rel=1e-3)
