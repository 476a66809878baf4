"""Configuration of a synthetic mapping run (all defaults sized for tests and the demo)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from nvsaug.errors import ConfigError

FORMATS = ("ros1", "ros2", "mcap", "csv")

#: topics written by synth (docs/run_formats.md §1)
TOPICS = {
    "image": "/camera/image/compressed",
    "camera_info": "/camera/camera_info",
    "usbl": "/usbl/position",
    "altimeter": "/altimeter",
    "compass": "/compass/imu",
}

#: where the log lives inside the run folder, per format
LOG_NAMES = {"ros1": "run.bag", "ros2": "bag", "mcap": "bag", "csv": "."}


@dataclass(frozen=True)
class SensorConfig:
    """Rates (Hz) and noise (1σ) of the simulated sensors."""

    camera_hz: float = 10.0
    usbl_hz: float = 2.0
    usbl_sigma_m: float = 0.15  # horizontal, per axis
    usbl_sigma_z_m: float = 0.3  # USBL depth (written, not used by ingest)
    usbl_outlier_fraction: float = 0.05  # gross outliers, at least one per run
    usbl_outlier_m: tuple[float, float] = (3.0, 8.0)  # outlier offset range
    altimeter_hz: float = 10.0
    altimeter_sigma_m: float = 0.02
    compass_hz: float = 20.0
    compass_yaw_sigma_deg: float = 0.8
    compass_tilt_sigma_deg: float = 0.3  # roll and pitch
    latency_ms: tuple[float, float] = (2.0, 25.0)  # bag receive time = stamp + U(latency)


@dataclass(frozen=True)
class SynthConfig:
    """One synthetic run: ``scene`` basin | pillar, ``seconds`` of logging, water ``turbidity`` clear | sea,
    mean camera ``depth`` (world z, negative below the surface; None = scene default), ``seed``,
    image size, camera rate ``fps``, log ``format`` ros1 | ros2 | mcap | csv."""

    scene: str = "basin"
    seconds: float = 20.0
    turbidity: str = "clear"
    depth: float | None = None
    seed: int = 0
    width: int = 320
    height: int = 240
    fps: float = 10.0
    format: str = "ros1"
    hfov_deg: float = 70.0
    jpeg_quality: int = 90
    noise_sigma: float = 0.012  # image sensor noise (1σ, fraction of full scale)
    drift: float = 0.08  # amplitude of the per-frame brightness drift (fraction)
    transients: bool = False  # fish, drifting particles and a tether in the frames (nvsaug.synth.transients)
    overlay: bool = False  # burned-in clock text + a fixed occluder (vehicle part, tether stub) in every frame
    #   (nvsaug.synth.overlay); not in the ground truth
    t0_ns: int = 1_700_000_000_000_000_000
    sensors: SensorConfig = field(default_factory=SensorConfig)
    lever_arm: tuple[float, float, float] = (0.0, 0.0, 0.0)  # camera centre in the body (FLU) frame, m; the
    #   USBL locates the body origin. Bags carry it in /tf_static (base_link → camera_link → camera_optical_frame)
    #: the ROV lamp's intensity (pyrender spot light at the camera): None = the scene's (LAMP_INTENSITY), 0 = daylight
    #   only (a shallow survey with the lamps off)
    lamp: float | None = None
    #: the camera's nose-down pitch, degrees: None = the path aims at the structure at the camera's height (steeper
    #   above it: −1.5 m over the basin looks 36° down, −3 m 8°); a number holds this pitch at every depth, as an ROV
    #   flying level with a fixed camera tilt does (plus the path's wobble)
    pitch_deg: float | None = None
    lens: str = "none"  # none | barrel | fisheye: frames through a real lens's radial distortion, logged with a calibration
    #   that does not match (nvsaug.synth.lens); the true lens is in run.json "camera"

    def __post_init__(self):
        from nvsaug.synth.scene import SCENES
        from nvsaug.synth.water import WATERS

        if self.scene not in SCENES:
            raise ConfigError(f"scene must be one of {SCENES}, got {self.scene!r}")
        if self.turbidity not in WATERS:
            raise ConfigError(f"turbidity must be one of {tuple(WATERS)}, got {self.turbidity!r}")
        if self.format not in FORMATS:
            raise ConfigError(f"format must be one of {FORMATS}, got {self.format!r}")
        if not self.seconds > 0:
            raise ConfigError(f"seconds must be > 0, got {self.seconds}")
        if self.width < 16 or self.height < 16:
            raise ConfigError(f"image size must be at least 16x16, got {self.width}x{self.height}")
        if self.depth is not None and self.depth >= 0:
            raise ConfigError(f"depth is world z (negative below the surface), got {self.depth}")
        if len(self.lever_arm) != 3 or max(abs(float(v)) for v in self.lever_arm) > 2.0:
            raise ConfigError(f"lever_arm must be x,y,z in metres (|v| <= 2), got {self.lever_arm}")
        if self.lamp is not None and not 0.0 <= float(self.lamp) <= 100.0:
            raise ConfigError(f"lamp is the lamp's intensity, 0 (off) to 100, got {self.lamp}")
        if self.pitch_deg is not None and not -60.0 <= float(self.pitch_deg) <= 60.0:
            raise ConfigError(f"pitch_deg is the camera's nose-down pitch, −60 to 60 degrees, got {self.pitch_deg}")
        if self.lens != "none":
            from nvsaug.synth.lens import LENSES

            if self.lens not in LENSES:
                raise ConfigError(f"lens must be none or one of {tuple(LENSES)}, got {self.lens!r}")

    def mean_depth(self) -> float:
        return self.depth if self.depth is not None else DEFAULT_DEPTH[self.scene]

    def to_json(self) -> dict:
        d = asdict(self)
        d["depth"] = self.mean_depth()
        return d


#: default mean depth per scene (the paper's D2 for the basin)
DEFAULT_DEPTH = {"basin": -3.0, "pillar": -3.0}
