"""Generated configs over the whole schema, with hostile values for every key.

Each config either loads and then runs (a short run on the simulated rig, in virtual time)
to an end with the light off, or is refused with one line naming the key (exit 2 at the
command line): never a traceback, a hang or a light left on. The run's length is capped
(its limits are checked by the refusals), and the ports and the camera are left simulated.
"""

from __future__ import annotations

import math
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from navctl.controller.config import RigConfig, load_config
from navctl.controller.live.loop import RunState
from navctl.controller.live.session import LiveRun
from navctl.hardware.errors import ConfigError

SKIPPED = {"laser.port", "aod.port", "camera.source", "propulsion_calibration",
           "orientation_calibration", "aod_calibration", "realtime"}


def keys_of(model: type[BaseModel], prefix: str = "") -> list[str]:
    out = []
    for name, field in model.model_fields.items():
        annotation = field.annotation
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            out += keys_of(annotation, f"{prefix}{name}.")
        elif f"{prefix}{name}" not in SKIPPED:
            out.append(f"{prefix}{name}")
    return out


KEYS = keys_of(RigConfig)
#: Values at the edges of what is sane, so that many generated configs load and run.
EDGE = st.sampled_from([0.001, 0.01, 0.05, 0.25, 0.3, 0.5, 0.99, 1.0, 2, 4, 5, 16, 20, 48, 64,
                        90.0, 179.9, 180.0, 1000, "onoff", "mindev", "always-on", "off",
                        "fixed", "full", "none", False, [1], [2, 1], [10.0, 10.0]])
HOSTILE_ONLY = st.sampled_from([
    math.nan, math.inf, -math.inf, 1e308, -1e308, 1e-300, -1.0, 0.0, 0, -1, 2**70, 1, 3,
    0.5, 12, 100000, "x", "", True, [], [math.nan, 1.0], [1e308, 0.0], [-1, 0], [99], {},
])
#: A few keys at the edges, and at most one with a hostile value.
CONFIGS = st.builds(lambda edge, hostile: edge | dict(hostile),
                    st.dictionaries(st.sampled_from(KEYS), EDGE, max_size=3),
                    st.lists(st.tuples(st.sampled_from(KEYS), HOSTILE_ONLY), max_size=1))


def nested(flat: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in flat.items():
        *sections, last = key.split(".")
        node = out
        for section in sections:
            node = node.setdefault(section, {})
        node[last] = value
    return out


@settings(max_examples=150)
@given(CONFIGS)
def test_a_generated_config_loads_and_ends_dark_or_is_refused_in_one_line(values):
    try:
        config = load_config(None, nested(values))
    except ConfigError as exc:
        message = str(exc)
        # names the key (a rule across keys, in its section, names the key in its text)
        assert "\n" not in message and any(key.rsplit(".", 1)[-1] in message
                                           for key in values), message
        return
    # it loads: a short run must end with both simulated devices off
    config = config.model_copy(update={"loop": config.loop.model_copy(update={
        "max_duration_s": min(config.loop.max_duration_s, 10.0),
        "lost_timeout_s": min(config.loop.lost_timeout_s, 5.0)}),
        "target": config.target.model_copy(update={
            "alignment_timeout_s": min(config.target.alignment_timeout_s, 10.0)})})
    run = LiveRun(config)
    try:
        result = run.execute()
    except ConfigError as exc:  # refused by a device (the simulated laser's maximum...)
        assert run.rig.safe_off.laser_off in (True, None) and "\n" not in str(exc)
        return
    rig = run.rig
    assert result.outcome in set(RunState), result.reason
    assert not (rig.sim.laser.emitting and rig.sim.aod.all_on)  # no light on the sample
    assert not rig.sim.laser.emitting and not any(rig.sim.aod.rf_on.values())


@pytest.mark.parametrize("key", KEYS)
def test_every_key_refuses_nan_and_infinity_or_wrong_types(key):
    """Each key alone: NaN, infinity and a string are refused in one line naming it (or, for
    a text key, the string is fine)."""
    for value in (math.nan, math.inf, "not-a-number"):
        try:
            load_config(None, nested({key: value}))
        except ConfigError as exc:
            assert key.rsplit(".", 1)[-1] in str(exc) and "\n" not in str(exc)
            continue
        assert isinstance(value, str), f"{key} accepted {value!r}"
