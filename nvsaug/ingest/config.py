"""Typed configuration and the error type of ``nvsaug ingest``."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from nvsaug.errors import NvsaugError


class IngestError(NvsaugError):
    """Bad mapping-run input. The message names the file / topic / field and says how to fix it."""


@dataclass(frozen=True)
class IngestConfig:
    """Settings of one ingest.

    rate            frames kept per second (Hz); kept stamps lie on a grid ``t0 + k/rate``.
    max_gap_s       sync gate: a frame is kept only if, for every sensor, it lies inside the span of
                    that sensor's accepted samples (no extrapolation) and its nearest accepted sample is
                    at most ``max_gap_s`` away.
    seabed_z        world z of the seabed (m); ``z = altimeter range + seabed_z``. None → run.json.
    *_topic         explicit topics (None → found by message type).
    intrinsics      calibration file overriding CameraInfo / camera.json: camera.json, an OpenCV FileStorage
                    YAML or a ROS camera_info YAML (:mod:`nvsaug.ingest.calib`); "auto": a focal prior from the
                    frame size, to be estimated by ``nvsaug recon --intrinsics auto``.
    body_camera     ``--body-camera`` FILE or ``x,y,z,roll,pitch,yaw`` (:mod:`nvsaug.ingest.extrinsics`).
    body_frame      tf frame of the vehicle body (FLU) that the compass orientation refers to.
    position_frame  tf frame whose position the USBL/odometry/GNSS fixes give (None: from the messages).
    nav_frame       "enu" | "ned": world axes of positions and orientations in the logs (NavSatFix is
                    geodetic and always converted to ENU); NED orientations are of an FRD body.
    geo_origin      (lat, lon, alt) of the local ENU origin for NavSatFix (None: run.json, else first fix).
    z_source        "altimeter" (z = range + seabed_z) | "depth" (z = −depth) | "auto" (altimeter when
                    the run has one, else depth).
    water_density   kg/m³ for ``FluidPressure`` → depth ``(p − surface_pressure_pa) / (ρ·g)``.
    mask            static-overlay mask (:mod:`nvsaug.mask`): "auto" (detected on the frames), "none", or an image
                    file (0 = masked, 255 = use) at the frames' size; written as ``images_mask.png``.
    usbl_gate_*     USBL outlier gate (see :mod:`nvsaug.ingest.outliers`).
    max_quat_norm_error  compass quaternions with ``| |q| − 1 |`` above this are normalised and counted.
    jpeg_quality    only used when an input frame is raw (``sensor_msgs/Image``): such frames go to PNG.
    """

    rate: float = 5.0
    max_gap_s: float = 0.5
    seabed_z: float | None = None
    image_topic: str | None = None
    camera_info_topic: str | None = None
    usbl_topic: str | None = None
    altimeter_topic: str | None = None
    compass_topic: str | None = None
    intrinsics: str | None = None
    body_camera: str | None = None
    body_frame: str = "base_link"
    position_frame: str | None = None
    nav_frame: str = "enu"
    geo_origin: tuple[float, float, float] | None = None
    z_source: str = "auto"
    depth_topic: str | None = None
    water_density: float = 1025.0
    mask: str = "auto"
    surface_pressure_pa: float = 101325.0
    usbl_gate_window: int = 2
    usbl_gate_sigma: float = 6.0
    usbl_gate_min_m: float = 1.0
    max_quat_norm_error: float = 1e-3

    def __post_init__(self):
        if not (self.rate > 0):
            raise IngestError(f"--rate must be > 0 Hz, got {self.rate}")
        if not (self.max_gap_s > 0):
            raise IngestError(f"--max-gap must be > 0 s, got {self.max_gap_s}")
        if self.usbl_gate_window < 1:
            raise IngestError(f"usbl_gate_window must be >= 1, got {self.usbl_gate_window}")
        if self.nav_frame not in ("enu", "ned"):
            raise IngestError(f"--nav-frame must be enu or ned, got {self.nav_frame!r}")
        if self.z_source not in ("auto", "altimeter", "depth"):
            raise IngestError(f"--z-from must be auto, altimeter or depth, got {self.z_source!r}")
        if not (self.water_density > 0):
            raise IngestError(f"--water-density must be > 0 kg/m³, got {self.water_density}")
        if self.geo_origin is not None and (len(self.geo_origin) != 3 or not -90 <= self.geo_origin[0] <= 90
                                            or not -180 <= self.geo_origin[1] <= 360):
            raise IngestError(f"--geo-origin must be LAT,LON[,ALT] in degrees (metres), got {self.geo_origin}")

    def to_json(self) -> dict:
        d = asdict(self)
        if d["intrinsics"] is not None and d["intrinsics"] != "auto":
            d["intrinsics"] = str(Path(d["intrinsics"]).resolve())
        if d["mask"] not in ("auto", "none"):
            d["mask"] = str(Path(d["mask"]).resolve())
        if d["body_camera"] is not None and Path(d["body_camera"]).is_file():
            d["body_camera"] = str(Path(d["body_camera"]).resolve())
        return d
