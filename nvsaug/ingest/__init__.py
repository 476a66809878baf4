"""nvsaug.ingest: mapping run (ROS1 / ROS2 bag or frames + CSV logs) → dataset (``docs/conventions.md``).

Library entry ``main(IngestConfig(...), run, out) -> out``; CLI ``nvsaug ingest RUN --out DATASET``.

Rules (each module's docstring has the details)
-----------------------------------------------
* Input (:mod:`.source`): a ``.bag``, a ROS2 bag folder, a CSV run folder (``docs/run_formats.md`` §2) or a
  folder holding exactly one of those; ``run.json`` beside it gives ``seabed_z`` and ``T_body_camera``.
* Topics (:mod:`.topics`): found by message type; several candidates → error listing them + the flag.
* Samples (:mod:`.streams`): NaN/inf → skipped; zero quaternion or ``orientation_covariance[0] == -1`` →
  skipped; non-unit quaternion → normalised (counted); bag header stamps out of order → sorted (counted),
  repeated stamp → first kept (counted); CSV rows out of order → error with file and row.
* USBL outliers (:mod:`.outliers`): iterative local Theil–Sen prediction residual, gate
  ``max(1.0 m, 6·σ̂)`` with ``σ̂ = median residual / 1.1774``; rejected fixes removed, frames bridged.
* Sync (:mod:`.sync`): per sensor, a frame must lie inside the sample span (never extrapolated) and within
  ``--max-gap`` (0.5 s) of its nearest sample; positions/ranges linear, orientation slerp.
* Sampling (:mod:`.sync`): grid ``t0 + k/rate``, nearest usable frame per window, corrupt frames
  (:mod:`.images`) fall back to the next-nearest, kept stamps never closer than ``0.75/rate``.
* Navigation (:mod:`.navmsgs`): positions from PointStamped / PoseStamped / PoseWithCovarianceStamped /
  Odometry / NavSatFix (→ local ENU), z from an altimeter or a depth sensor, ``--nav-frame ned`` converted.
* Mounting (:mod:`.extrinsics`, :mod:`.tf`): ``T_body_camera`` from ``--body-camera``, ``/tf_static``, run.json
  or the default; the position-fix lever arm from tf.
* Intrinsics (:mod:`.calib`, :mod:`nvsaug.camcheck`): CameraInfo, camera.json, OpenCV / ROS YAML, or
  ``auto``; checked for plausibility before any frame is written.
* Pose (:mod:`.pipeline`): ``T_wc = [R_compass | (fix_xy − (R·t_bp)_xy, range + seabed_z | −depth)] · T_body_camera``.
* Output (:mod:`.writer`): built in ``.<out>.ingest-tmp-<pid>`` beside ``--out`` and renamed; an existing
  ``--out`` is replaced only if it is an earlier ingest output; rerun with the same input + config skips.
  Files: ``dataset.json`` (kind "camera"), ``images/<t_ns>.jpg`` (JPEG bytes copied) or ``.png`` (raw
  images), ``poses.csv``, ``sensors.csv`` (readings at frame times, gaps to the nearest samples, flags),
  ``ingest_report.json`` (frames read / kept / dropped by reason, sensor rates, skips, outliers, time span).
"""

from .config import IngestConfig, IngestError


def main(conf: IngestConfig, run, out, **kw):
    """See :func:`nvsaug.ingest.pipeline.main`."""
    from .pipeline import main as _main

    return _main(conf, run, out, **kw)


__all__ = ["IngestConfig", "IngestError", "main"]
