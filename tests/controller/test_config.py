"""Configuration: TOML, strictness, flags on top, the example file, ``navctl config --show``."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from pydantic import BaseModel

from navctl.controller.commands.cli import main
from navctl.controller.config import RigConfig, load_config, to_toml
from navctl.hardware.errors import ConfigError

EXAMPLE = Path(__file__).resolve().parents[2] / "rig.example.toml"


def keys_of(model: type[BaseModel], prefix: str = "") -> set[str]:
    out = set()
    for name, field in model.model_fields.items():
        annotation = field.annotation
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            out |= keys_of(annotation, f"{prefix}{name}.")
        else:
            out.add(f"{prefix}{name}")
    return out


def test_the_example_documents_every_key_and_loads_to_the_defaults():
    text = EXAMPLE.read_text()
    config = load_config(EXAMPLE)
    assert config.model_dump() == RigConfig().model_dump()
    section = ""
    documented = set()
    for line in text.splitlines():
        raw = line.strip()
        if raw.startswith("["):
            section = raw.split("]")[0].strip("[") + "."
            documented.add(section.rstrip("."))  # a free-form table (experiment) is its key
            continue
        candidate = raw.lstrip("#").strip() if raw.startswith("#") else raw
        key = candidate.split("=")[0].strip() if "=" in candidate else ""
        if key.isidentifier():
            documented.add(section + key)
    missing = {k for k in keys_of(RigConfig) if k not in documented and not k.startswith(
        "sim.pixel_size_um")}
    assert not missing, f"rig.example.toml does not document {sorted(missing)}"


def test_flags_override_the_file(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text('[strategy]\nname = "mindev"\nalpha0_deg = 40\n[loop]\nperiod_s = 1.0\n')
    config = load_config(path, {"strategy": {"alpha0_deg": 20.0}})
    assert (config.strategy.name, config.strategy.alpha0_deg, config.loop.period_s) == (
        "mindev", 20.0, 1.0)


@pytest.mark.parametrize("text, message", [
    ("[loop]\nperod_s = 1\n", "unknown key 'loop.perod_s' (allowed here: period_s"),
    ("[lop]\nperiod_s = 1\n", "unknown key 'lop'"),
    ("[strategy]\nname = 'fast'\n", "choose one of: onoff"),
    ("[loop]\nperiod_s = 0\n", "loop.period_s: Input should be greater than or equal to 0.01 "
                              "(got 0)"),
    ("[strategy]\nv_max_um_s = 0.5\n", "exceeds what the calibration"),
    ("[loop\n", "is not valid TOML"),
])
def test_mistakes_in_the_file_are_one_clear_line(tmp_path, text, message):
    path = tmp_path / "rig.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert message in str(info.value) and str(path) in str(info.value)
    assert "\n" not in str(info.value)


def test_a_missing_config_file(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "nope.toml")


def test_config_show_prints_toml_that_loads_back(capsys, tmp_path):
    assert main(["config", "--show", "--strategy", "linscl", "--period", "0.25"]) == 0
    text = capsys.readouterr().out
    data = tomllib.loads(text)
    assert data["strategy"]["name"] == "linscl" and data["loop"]["period_s"] == 0.25
    assert RigConfig.model_validate(data).strategy.name == "linscl"
    written = to_toml(RigConfig())
    assert written.startswith("# not set (their defaults apply): ") and "laser.port" in written
    assert RigConfig.model_validate(tomllib.loads(written)) == RigConfig()


def test_the_particle_diameter_in_px_follows_the_pixel_size():
    config = load_config(None, {"camera": {"pixel_size_um": 0.5}})
    assert config.imaging_settings().particle_diameter_px == pytest.approx(4.2 / 0.5)
    fixed = load_config(None, {"imaging": {"particle_diameter_px": 20.0}})
    assert fixed.imaging_settings().particle_diameter_px == 20.0


def test_recorded_crops_must_hold_the_analysis_window():
    with pytest.raises(ConfigError, match=r"recording.roi_size_px \(48\) must be at least"):
        load_config(None, {"recording": {"roi_size_px": 48}})
    assert load_config(None, {"recording": {"roi_size_px": 48, "frames": "full"}})
