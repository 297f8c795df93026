"""navctl's configuration: frozen, strict pydantic models read from TOML, CLI flags on top.

Every section and key is documented in ``rig.example.toml``. Unknown keys (typos) and values
outside their range fail with one line naming the key, the value and what is allowed.
A port left empty means that device is simulated; a camera ``sim`` means the simulated rig.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    model_validator,
)

from navctl.controller.policy_files import check_strategy_name
from navctl.hardware.calibration import PropulsionCalibration
from navctl.hardware.errors import ConfigError, InputFileError
from navctl.hardware.illumination import OpticalCalibration, SpotOptics
from navctl.hardware.serial_port import SerialSettings
from navctl.imaging import ImagingSettings
from navctl.sim_camera.physics import PARTICLE_DIAMETER_UM, placement_fits
from navctl.sim_camera.settings import SimRigSettings

#: Every model: frozen, no unknown keys, no NaN or infinity in any float (each field also has a
#: sane range: a value outside it would hang a run or exhaust memory, not just look odd).
_STRICT = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class SerialDeviceConfig(BaseModel):
    """How to reach a serial device; ``port`` empty: the device is simulated."""

    model_config = _STRICT
    port: str | None = Field(None, min_length=1, description="device path or pyserial URL")
    baudrate: int = Field(115200, ge=50, le=10_000_000)
    timeout_s: float = Field(0.5, gt=0.0, le=30.0)
    write_timeout_s: float = Field(0.5, gt=0.0, le=30.0)
    retries: int = Field(1, ge=0, le=5)
    command_terminator: str = Field("\r", min_length=1, max_length=4,
                                    description="ends every command")
    reply_terminator: str = Field("\r\n", min_length=1, max_length=4,
                                  description="ends every reply line")

    def serial_settings(self, url: str | None = None) -> SerialSettings:
        """The port's settings: on ``port``, or on ``url`` when given (the other instrument's
        port, to switch off what answered there in this device's protocol)."""
        where = url if url is not None else self.port
        if where is None:
            raise ConfigError("a simulated device has no serial port")
        return SerialSettings(url=where, baudrate=self.baudrate, timeout_s=self.timeout_s,
                              write_timeout_s=self.write_timeout_s, retries=self.retries)

    @property
    def terminators(self) -> tuple[bytes, bytes]:
        """(command, reply) terminators as bytes."""
        return self.command_terminator.encode(), self.reply_terminator.encode()


class LaserConfig(SerialDeviceConfig):
    """The Cobolt-compatible laser (115200 baud, CR out, CR LF back)."""

    max_power_w: float = Field(0.25, gt=0.0, le=100.0,
                               description="the most navctl will ever set")


class AodConfig(SerialDeviceConfig):
    """The MPDS-compatible AOD RF driver (57600 baud, CR out, LF CR back)."""

    baudrate: int = Field(57600, ge=50, le=10_000_000)
    reply_terminator: str = Field("\n\r", min_length=1, max_length=4,
                                  description="ends every reply line")
    channels: tuple[Annotated[int, Field(ge=1, le=8)], ...] = Field(
        (1, 2), min_length=1, max_length=8, description="MPDS drivers have 1 to 8 channels")
    rf_power_dbm: float | None = Field(None, ge=0.0, le=22.0,
                                       description="set on every channel at connect")

    @model_validator(mode="after")
    def _distinct(self) -> AodConfig:
        if len(set(self.channels)) != len(self.channels):
            raise ValueError(f"channels must be distinct, got {list(self.channels)}")
        return self


class CameraConfig(BaseModel):
    model_config = _STRICT
    source: str = Field("sim", min_length=1, description="sim | opencv:N | mmcore:CONFIG | "
                        "a recording (TIFF, folder, video)")
    timeout_s: float = Field(1.0, gt=0.0, le=60.0)
    pixel_size_um: float = Field(0.305, ge=0.01, le=100.0, description="set here, it wins "
                                 "over a Micro-Manager configuration's pixel size")
    mm_device: str | None = Field(None, min_length=1, description="mmcore: the camera device "
                                  "(default: the configuration's core camera)")
    exposure_ms: float | None = Field(None, gt=0.0, le=60_000.0,
                                      description="mmcore: the camera's exposure")


class StrategyConfig(BaseModel):
    model_config = _STRICT
    #: a strategy's name or policy:NAME|FILE (the table is read when the run starts)
    name: Annotated[str, AfterValidator(check_strategy_name)] = "onoff"
    alpha0_deg: float = Field(63.0, gt=0.0, le=180.0)
    v_max_um_s: float = Field(0.2, gt=0.0, le=1000.0)


class TargetConfig(BaseModel):
    model_config = _STRICT
    distance_um: float = Field(30.0, gt=0.0, le=100_000.0,
                               description="from the start, along direction_deg")
    direction_deg: float = Field(0.0, ge=-360.0, le=360.0,
                                 description="0 = +x (columns), 90 = +y (rows, down)")
    position_um: tuple[float, float] | None = Field(
        None, description="an absolute target in image µm instead (x, y)")
    waypoints_um: tuple[tuple[float, float], ...] | None = Field(
        None, min_length=1, max_length=100, description="a path instead: the particle is "
        "steered to each point in turn (image µm); T, D, E, S cover the whole path")
    per_particle_um: tuple[tuple[float, float], ...] | None = Field(
        None, min_length=1, max_length=500, description="several particles ([many]): the "
        "target of each, in the order of their ids (image µm); else each goes distance_um "
        "ahead of where its p points")
    diameter_um: float = Field(PARTICLE_DIAMETER_UM, gt=0.0, le=1000.0)
    wait_for_alignment: bool = Field(False, description="blank until p points at the target")
    alignment_tolerance_deg: float = Field(15.0, gt=0.0, le=180.0)
    alignment_timeout_s: float = Field(900.0, gt=0.0, le=86_400.0)

    @model_validator(mode="after")
    def _reachable(self) -> TargetConfig:
        if self.position_um is None and self.distance_um <= self.diameter_um / 2:
            raise ValueError(f"distance_um must exceed the target radius (diameter_um / 2 "
                             f"= {self.diameter_um / 2:g} µm), got {self.distance_um!r}")
        return self


class LoopConfig(BaseModel):
    model_config = _STRICT
    period_s: float = Field(0.5, ge=0.01, le=60.0)
    max_duration_s: float = Field(6 * 3600.0, gt=0.0, le=7 * 86_400.0, description="a week "
                                  "at most")
    lost_timeout_s: float = Field(5.0, gt=0.0, le=3600.0,
                                  description="particle unseen this long: LOST")
    in_plane_p_px: float = Field(1.45, gt=0.0, le=1000.0,
                                 description="|p| of an in-plane particle")
    orientation_min_fraction: float = Field(
        0.0, ge=0.0, lt=1.0, description="blank while |p| is below this fraction of "
        "in_plane_p_px (orientation unknown); 0 = off, as in the paper")


class ManyConfig(BaseModel):
    """Several particles steered at once, each to its own target, by spots of light
    (docs/many.md). ``particles``: how many the loop steers (the first found, by id; ``all``:
    every particle found at the start); 1 is the paper's one-particle run."""

    model_config = _STRICT
    particles: Annotated[int, Field(ge=1, le=500)] | Literal["all"] = Field(
        1, description="particles steered at once, each to its own target "
        "(all: every one found at the start); the simulated rig places as many")
    min_separation_um: float = Field(
        12.6, ge=0.0, le=10_000.0, description="two steered particles "
        "closer than this (centre to centre) are not both driven towards each other: the "
        "higher id is blanked")
    clearance_um: float = Field(
        8.4, ge=0.0, le=10_000.0, description="a new leg passes no "
        "closer than this to another leg in progress or another particle")
    margin_um: float = Field(
        20.0, ge=0.0, le=10_000.0, description="a target is at least this far inside the "
        "camera's field (a leg's path wanders: nearer the edge, particles leave the field; "
        "at 8.4 µm 8 of 100 legs at N = 10 were lost, at 20 µm none of 300)")
    max_turn_deg: float = Field(
        180.0, ge=0.0, le=180.0, description="a leg's direction is at most this far from p "
        "(none fits: the particle waits, dark, for p to turn), so every leg starts pointing "
        "at its target, as the paper's runs do")
    start_in_plane: float = Field(
        0.9, ge=0.0, le=1.0, description="a leg l ahead of the particle starts once |p| is at "
        "least this fraction of an in-plane particle's (the paper's runs start in the plane, "
        "pointing at the target; a tilted start is slower); 0: at once")


class WatchdogConfig(BaseModel):
    """An external hardware watchdog fed a heartbeat line (docs/watchdog.md); ``port`` not
    set: no watchdog (the summary says so)."""

    model_config = _STRICT
    port: str | None = Field(None, min_length=1, description="device path or pyserial URL")
    baudrate: int = Field(9600, ge=50, le=10_000_000)
    command: str = Field("HB", min_length=1, max_length=32, pattern=r"^[ -~]+$",
                         description="the heartbeat line (printable ASCII)")
    timeout_s: float = Field(2.0, ge=0.2, le=60.0, description="the watchdog blanks when no "
                             "line came for this long; navctl writes one every timeout_s / 4")
    write_timeout_s: float = Field(0.5, gt=0.0, le=30.0)

    def serial_settings(self) -> SerialSettings:
        if self.port is None:
            raise ConfigError("no watchdog port")
        return SerialSettings(url=self.port, baudrate=self.baudrate, timeout_s=0.5,
                              write_timeout_s=self.write_timeout_s, retries=0)


class RecordingConfig(BaseModel):
    model_config = _STRICT
    frames: Literal["roi", "full", "none"] = "roi"
    roi_size_px: int = Field(64, ge=16, le=4096)


class RecordConfig(BaseModel):
    """Where runs are recorded: ``--record`` alone, and every run with a real device (unless
    ``--no-record``), records into ``root``."""

    model_config = _STRICT
    root: str = Field("runs", min_length=1, max_length=4096,
                      description="the data folder (relative to the working directory)")


#: An [experiment] key: a word of letters, digits, "_", "-" or "." (a TOML bare key).
ExperimentKey = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[\w.-]+$")]
ExperimentValue = Annotated[str, Field(max_length=2000)]


class RigConfig(BaseModel):
    """Everything ``navctl run`` needs (sections of ``rig.toml``)."""

    model_config = _STRICT
    seed: int = Field(0, ge=0, lt=2**63)
    realtime: bool = Field(False, description="pace the simulated rig at the period")
    propulsion_calibration: str | None = Field(
        None, description="a file from navctl calibrate propulsion; replaces [calibration]")
    orientation_calibration: str | None = Field(
        None, description="a file from navctl calibrate orientation; sets loop.in_plane_p_px")
    aod_calibration: str | None = Field(
        None, description="a file from navctl calibrate aod: the AOD map spot mode uses")
    laser: LaserConfig = Field(default_factory=LaserConfig)
    aod: AodConfig = Field(default_factory=AodConfig)
    camera: CameraConfig = Field(default_factory=CameraConfig)
    strategy: StrategyConfig = Field(default_factory=StrategyConfig)
    target: TargetConfig = Field(default_factory=TargetConfig)
    loop: LoopConfig = Field(default_factory=LoopConfig)
    imaging: ImagingSettings = Field(default_factory=ImagingSettings)
    optics: OpticalCalibration = Field(default_factory=OpticalCalibration)
    calibration: PropulsionCalibration = Field(default_factory=PropulsionCalibration)
    spots: SpotOptics = Field(default_factory=SpotOptics)
    recording: RecordingConfig = Field(default_factory=RecordingConfig)
    record: RecordConfig = Field(default_factory=RecordConfig)
    watchdog: WatchdogConfig = Field(default_factory=WatchdogConfig)
    experiment: dict[ExperimentKey, ExperimentValue] = Field(
        default_factory=dict, max_length=50, description="free-form strings kept with the "
        "run (sample, operator, ...): in run.json, the frames' OME metadata and the summary")
    sim: SimRigSettings = Field(default_factory=SimRigSettings)
    many: ManyConfig = Field(default_factory=ManyConfig)

    @model_validator(mode="after")
    def _consistent(self) -> RigConfig:
        speed = self.calibration.max_speed_um_s
        if self.strategy.v_max_um_s > speed * (1 + 1e-9):
            raise ValueError(
                f"strategy.v_max_um_s {self.strategy.v_max_um_s} exceeds what the calibration's "
                f"maximum intensity gives ({speed:.4g} µm/s); lower strategy.v_max_um_s, or "
                "raise calibration.max_intensity_w_mm2 or calibration.slope_um_s_per_w_mm2, or "
                "lower calibration.threshold_w_mm2")
        if self.recording.frames == "roi" and \
                self.recording.roi_size_px < self.imaging.roi_size_px + 4:
            raise ValueError(
                f"recording.roi_size_px ({self.recording.roi_size_px}) must be at least "
                f"imaging.roi_size_px + 4 ({self.imaging.roi_size_px + 4}), so that a recorded "
                "crop holds the whole analysis window and replay can redo the detection exactly")
        if "pixel_size_um" in self.sim.model_fields_set and \
                self.sim.pixel_size_um != self.camera.pixel_size_um:
            raise ValueError("set the pixel size as camera.pixel_size_um, not sim.pixel_size_um")
        sim = self.sim_settings()  # the field at the camera's pixel size
        if sim.particles > 1 and sim.start_px is not None:
            raise ValueError(f"sim.start_px places one particle; the seed places all "
                             f"{sim.particles} (many.particles / sim.particles = "
                             f"{sim.particles}): leave sim.start_px out")
        problem = placement_fits(sim.particles, sim.field_um, sim.diameter_um, sim.diameter_um)
        if problem is not None:
            raise ValueError(f"sim.particles = {sim.particles} at camera.pixel_size_um = "
                             f"{self.camera.pixel_size_um:g}: {problem}")
        return self

    @property
    def all_simulated_devices(self) -> bool:
        return self.simulated_camera and not self.laser.port and not self.aod.port

    @property
    def simulated_camera(self) -> bool:
        return self.camera.source == "sim"

    @property
    def real_hardware(self) -> bool:
        """A real serial device (a watchdog too) or a live camera: the run must keep real
        time."""
        return bool(self.laser.port or self.aod.port or self.watchdog.port
                    or self.camera.source.startswith(("opencv:", "mmcore:")))

    def imaging_settings(self) -> ImagingSettings:
        """The imaging settings, with the particle diameter in px following the pixel size
        unless it was set explicitly."""
        if "particle_diameter_px" in self.imaging.model_fields_set:
            return self.imaging
        return self.imaging.model_copy(update={
            "particle_diameter_px": self.sim.diameter_um / self.camera.pixel_size_um})

    @property
    def steered_particles(self) -> int | None:
        """How many particles the loop steers (None: all it finds)."""
        many = self.many.particles
        return None if many == "all" else many

    def sim_settings(self) -> SimRigSettings:
        """The simulated rig's settings: the camera's pixel size, and as many particles as
        the loop steers ([many] particles) unless [sim] particles says otherwise."""
        update: dict[str, Any] = {"pixel_size_um": self.camera.pixel_size_um}
        if "particles" not in self.sim.model_fields_set and self.steered_particles is not None:
            update["particles"] = self.steered_particles
        return self.sim.model_copy(update=update)


# -- loading -------------------------------------------------------------------------------------

def describe(error: ValidationError, source: str,
              flags: Mapping[str, str] | None = None) -> str:
    """The first problem of a validation error as one line naming the key and the value (and
    the flag, when ``flags`` maps the key to the flag that set it)."""
    first = error.errors()[0]
    key = ".".join(str(part) for part in first["loc"]) or "(top level)"
    flag = (flags or {}).get(key)
    if flag is not None:
        message = first["msg"].removeprefix("Value error, ").replace("Input should be",
                                                                       "must be")
        return f"{flag} {first.get('input')!r}: {message} (the rule of the config key {key})"
    if first["type"] == "extra_forbidden":
        section = first["loc"][:-1]
        model: Any = RigConfig
        for part in section:
            field = model.model_fields.get(str(part))
            model = field.annotation if field is not None else None
            if model is None or not isinstance(model, type):
                break
        allowed = ", ".join(model.model_fields) if isinstance(model, type) and issubclass(
            model, BaseModel) else "see rig.example.toml"
        return f"{source}: unknown key {key!r} (allowed here: {allowed})"
    message = first["msg"].removeprefix("Value error, ")
    value = first.get("input")
    shown = "" if isinstance(value, Mapping) else f" (got {_short(value)})"
    return f"{source}: {key}: {message}{shown}"


def _short(value: Any, limit: int = 80) -> str:
    """``repr(value)``, cut to ``limit`` characters: an error stays one readable line."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit - 5]}...{text[-2:]} " \
        f"({len(text)} characters)"


def _merge(base: dict[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def read_toml(path: Path) -> dict[str, Any]:
    """The TOML file as a dict; ConfigError for a missing, unreadable or malformed file."""
    from navctl.controller.inputs import read_text

    try:
        text = read_text(path, "config")
    except InputFileError as exc:
        hint = (" (start from the example: cp rig.example.toml rig.toml)"
                if path.name == "rig.toml" and "does not exist" in str(exc) else "")
        raise ConfigError(f"{exc}{hint}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {str(path)!r} is not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(f"config file {str(path)!r} is nested too deeply") from None


def load_config(path: Path | None = None, overrides: Mapping[str, Any] | None = None,
                flags: Mapping[str, str] | None = None,
                base: Mapping[str, Any] | None = None) -> RigConfig:
    """Defaults (or ``base``, a config's JSON form), then the TOML file (if any), then
    ``overrides`` (nested dict, from flags).

    The same rules hold for a key and the flag that sets it: a bad value in the file is
    reported as the file's, one from the command line names the flag (``flags`` maps dotted
    keys to flag names)."""
    data = read_toml(path) if path is not None else {}
    if base is not None:
        data = _merge(dict(base), data)
    source = str(path) if path is not None else "config"
    if path is not None:
        try:
            RigConfig.model_validate(data)  # report the file's own mistakes as the file's
        except ValidationError as exc:
            raise ConfigError(describe(exc, source)) from None
    merged = _merge(data, overrides or {})
    try:
        return RigConfig.model_validate(_with_calibration_files(merged, path))
    except ValidationError as exc:
        raise ConfigError(describe(exc, source if not overrides else
                                    f"{source} with the command line", flags)) from None


def _with_calibration_files(data: dict[str, Any], config_path: Path | None) -> dict[str, Any]:
    """Put the values of the calibration files named in ``data`` where they belong (paths
    are relative to the config file)."""
    from navctl.controller.calibration_files import read_calibration

    base = config_path.parent if config_path is not None else Path.cwd()
    for kind in ("propulsion", "orientation", "aod"):
        if data.get(f"{kind}_calibration"):  # from here on, an absolute path
            data = data | {f"{kind}_calibration": str(
                (base / data[f"{kind}_calibration"]).resolve())}
    if data.get("aod_calibration"):  # read when spot mode is enabled; checked now
        from navctl.controller.calibration_files import read_aod_calibration

        read_aod_calibration(Path(data["aod_calibration"]))
    if data.get("propulsion_calibration"):
        fit = read_calibration(Path(data["propulsion_calibration"]), "propulsion")
        data = _merge(data, {"calibration": {k: fit[k] for k in (
            "threshold_w_mm2", "slope_um_s_per_w_mm2", "max_intensity_w_mm2")}})
    if data.get("orientation_calibration"):
        orient = read_calibration(Path(data["orientation_calibration"]), "orientation")
        data = _merge(data, {"loop": {"in_plane_p_px": orient["in_plane_p_px"]}})
    return data


def to_toml(config: BaseModel) -> str:
    """The config as TOML (what ``navctl config --show`` prints, written by tomli-w); keys
    that are not set (TOML has no null) are named in a comment at the top."""
    import tomli_w

    unset: list[str] = []

    def without_none(data: dict[str, Any], prefix: str) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in data.items():
            if value is None:
                unset.append(prefix + key)
            elif isinstance(value, dict):
                out[key] = without_none(value, f"{prefix}{key}.")
            else:
                out[key] = value
        return out

    data = without_none(config.model_dump(mode="json"), "")
    header = f"# not set (their defaults apply): {', '.join(unset)}\n\n" if unset else ""
    return header + tomli_w.dumps(data)
