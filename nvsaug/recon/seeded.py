"""A model seeded from the vehicle's track, for runs the mapper cannot initialise.

Incremental SfM must first find an initial pair with enough inliers and parallax. In a turbid, forward-looking run
the verified pairs hold 20–60 inliers, most of them classified planar or panoramic (little parallax), and 3 of 10
mapper seeds grew a model of 2 frames from the pair they chose. Yet every frame has a pose measured by the vehicle:

1. every image of the database is placed at its prior pose (USBL x, y, altimeter z, compass), in the world frame;
2. ``rounds`` times: the points are triangulated from the database's verified matches at the current poses
   (:func:`pycolmap.triangulate_points`, COLMAP's triangulator and its filters), then the poses and points are
   adjusted with the priors (:func:`nvsaug.recon.prior_ba.refine_with_priors`, at the priors' true sigmas);
3. images that observe fewer than ``min_points`` points (COLMAP's minimum for registering an image,
   ``abs_pose_min_num_inliers``) are deregistered: nothing but their prior places them.

Retriangulating at the adjusted poses is what recovers the geometry: the first triangulation, at poses as noisy as
the USBL (13.6 cm median, 49 cm worst on the sea-forward run), keeps points that bend the worst frames; the rounds
after it replace them (26 → 7.4 cm worst). On the runs of ``benchmarks/recon.py`` the seeded model is as accurate as
the mapper's (docs/results.md). The model goes through recon's checks like any other: the registered share, the
focal check, the reprojection error and the alignment.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nvsaug.geometry import pose_to_colmap, quat_to_matrix
from nvsaug.recon.prior_ba import PriorBAConfig, refine_with_priors


@dataclass
class SeededConfig:
    rounds: int = 3          # triangulate → adjust with the priors, this many times
    min_points: int = 30     # an image observing fewer points is deregistered (COLMAP's abs_pose_min_num_inliers)
    num_threads: int = -1


def _images_at_priors(db_path: Path, names: list[str], centres: np.ndarray, quats: np.ndarray):
    """A reconstruction with the database's cameras and its images ``names`` registered at the poses ``centres``,
    ``quats`` (camera-to-world, w x y z); → (reconstruction, rows of ``names`` in database order)."""
    import pycolmap

    with pycolmap.Database.open(db_path) as db:
        cameras, images = db.read_all_cameras(), db.read_all_images()
    rec = pycolmap.Reconstruction()
    for cam in cameras:
        rec.add_camera_with_trivial_rig(cam)
    row = {n: k for k, n in enumerate(names)}
    q_cw, t_cw = pose_to_colmap(centres, quats)
    R_cw = quat_to_matrix(q_cw)
    rows = []
    for im in images:
        k = row.get(im.name)
        if k is None:
            continue
        rec.add_image_with_trivial_frame(pycolmap.Image(name=im.name, camera_id=im.camera_id, image_id=im.image_id),
                                         pycolmap.Rigid3d(pycolmap.Rotation3d(R_cw[k]), t_cw[k]))
        rows.append(k)
    return rec, rows


def seeded_model(db_path: Path, image_dir: Path, work: Path, names: list[str], centres: np.ndarray,
                 quats: np.ndarray, sigmas, sigma_rot_deg: float, triangulation_options,
                 conf: SeededConfig | None = None):
    """The model of the module doc; → ``(reconstruction, info)``. The priors as for
    :func:`nvsaug.recon.prior_ba.refine_with_priors`: ``centres`` (N, 3), ``quats`` (N, 4, camera-to-world, w x y z)
    of the images ``names`` and their centre sigmas (N, 3) or (3,); ``triangulation_options``: the mapper's
    ``IncrementalPipelineOptions`` (its triangulation and filter settings); ``work``: a scratch folder."""
    import pycolmap

    conf = conf or SeededConfig()
    centres, quats = np.asarray(centres, dtype=np.float64), np.asarray(quats, dtype=np.float64)
    sigmas = np.broadcast_to(np.asarray(sigmas, dtype=np.float64), (len(names), 3))
    rec, rows = _images_at_priors(db_path, names, centres, quats)
    used = [names[k] for k in rows]
    work.mkdir(parents=True, exist_ok=True)
    pconf = PriorBAConfig(stages=(1.0,), num_threads=conf.num_threads)
    rounds = []
    for _ in range(conf.rounds):
        rec = pycolmap.triangulate_points(rec, db_path, image_dir, work, clear_points=True,
                                          options=triangulation_options)
        points = int(rec.num_points3D())
        info = refine_with_priors(rec, used, centres[rows], quats[rows], sigmas[rows], sigma_rot_deg, pconf)
        rounds.append({"points": points, "seconds": info["seconds"],
                       "centre_moved_m": info["centre_moved_m"]["median"],
                       "reprojection_px": info["reprojection_px"][1]})
    dropped = []
    for iid in list(rec.reg_image_ids()):
        im = rec.images[iid]
        if im.num_points3D < conf.min_points:
            dropped.append(im.name)
            rec.deregister_frame(im.frame_id)
    return rec, {"images": len(used), "registered": len(used) - len(dropped), "dropped": dropped[:20],
                 "num_dropped": len(dropped), "rounds": rounds, "min_points": conf.min_points}
