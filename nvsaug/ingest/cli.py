"""``nvsaug ingest RUN --out DATASET ...`` (see :mod:`nvsaug.ingest`)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def ingest(
    run: Path = typer.Argument(..., help="ROS1 .bag, ROS2 bag folder (sqlite3/mcap), or frames + CSV folder"),
    out: Path = typer.Option(..., "--out", help="dataset folder to write"),
    rate: float = typer.Option(5.0, "--rate", help="frames kept per second (Hz)"),
    seabed_z: Optional[float] = typer.Option(None, "--seabed-z", help="world z of the seabed (m); else run.json"),
    max_gap: float = typer.Option(0.5, "--max-gap", help="max distance (s) from a frame to its nearest sample of "
                                  "each sensor; frames outside a sensor's span are never extrapolated"),
    image_topic: Optional[str] = typer.Option(None, "--image-topic"),
    camera_info_topic: Optional[str] = typer.Option(None, "--camera-info-topic"),
    usbl_topic: Optional[str] = typer.Option(None, "--usbl-topic"),
    altimeter_topic: Optional[str] = typer.Option(None, "--altimeter-topic"),
    compass_topic: Optional[str] = typer.Option(None, "--compass-topic"),
    intrinsics: Optional[str] = typer.Option(None, "--intrinsics", help="calibration overriding CameraInfo / "
                                             "camera.json: camera.json, OpenCV calibration YAML or ROS camera_info "
                                             "YAML; 'auto': a focal prior (then nvsaug recon --intrinsics auto)"),
    body_camera: Optional[str] = typer.Option(None, "--body-camera", help="camera mounting: 4x4 JSON file "
                                              "(T_body_camera, OpenCV axes) or x,y,z,roll,pitch,yaw (m, rad, "
                                              "REP-103 camera_link in the body frame); overrides tf and run.json"),
    body_frame: str = typer.Option("base_link", "--body-frame", help="tf frame of the vehicle body (FLU)"),
    position_frame: Optional[str] = typer.Option(None, "--position-frame", help="tf frame the position fixes "
                                                 "locate (default: Odometry child_frame_id / NavSatFix frame_id)"),
    nav_frame: str = typer.Option("enu", "--nav-frame", help="enu | ned: axes of the logged positions and "
                                  "orientations (NED: heading clockwise from north, FRD body)"),
    geo_origin: Optional[str] = typer.Option(None, "--geo-origin", help="LAT,LON[,ALT] of the local ENU origin "
                                             "for NavSatFix (default: run.json geo_origin, else the first fix)"),
    z_from: str = typer.Option("auto", "--z-from", help="auto | altimeter (z = range + seabed_z) | depth "
                               "(z = -depth, FluidPressure or --depth-topic)"),
    depth_topic: Optional[str] = typer.Option(None, "--depth-topic", help="FluidPressure, or std_msgs Float64/"
                                              "Float32 depth in metres"),
    water_density: float = typer.Option(1025.0, "--water-density", help="kg/m³ for pressure → depth"),
    mask: str = typer.Option("auto", "--mask", help="static-overlay mask (burned-in text, tether, vehicle parts) "
                             "kept out of SfM features and field training: auto (detected on the frames) | none | "
                             "FILE (PNG at the frames' size, 0 = masked, 255 = use); written as images_mask.png"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an --out made from other inputs/options"),
) -> None:
    """Turn a mapping run into a dataset (poses.csv, images/, sensors.csv, ingest_report.json)."""
    from . import IngestConfig, IngestError, main

    origin = None
    if geo_origin:
        try:
            origin = tuple(float(v) for v in geo_origin.split(","))
        except ValueError:
            raise IngestError(f"--geo-origin {geo_origin!r}: expected LAT,LON[,ALT] (degrees, metres)") from None
        origin = origin + (0.0,) if len(origin) == 2 else origin
    conf = IngestConfig(rate=rate, max_gap_s=max_gap, seabed_z=seabed_z, image_topic=image_topic,
                        camera_info_topic=camera_info_topic, usbl_topic=usbl_topic,
                        altimeter_topic=altimeter_topic, compass_topic=compass_topic,
                        intrinsics=str(intrinsics) if intrinsics else None, body_camera=body_camera,
                        body_frame=body_frame, position_frame=position_frame, nav_frame=nav_frame,
                        geo_origin=origin, z_source=z_from, depth_topic=depth_topic, water_density=water_density,
                        mask=mask)
    main(conf, run, out, overwrite=overwrite)  # errors: the one boundary in nvsaug.cli (one line, exit 2)


def register(app: typer.Typer) -> None:
    app.command("ingest")(ingest)
