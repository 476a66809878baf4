"""``nvsaug recon``: SfM registration of a run and alignment to its USBL frame."""

from __future__ import annotations

from pathlib import Path

import typer


def recon(
    dataset: Path = typer.Argument(..., help="dataset folder (dataset.json, images/, poses.csv)"),
    out: Path = typer.Option(..., "--out", help="output folder RECON (sparse/, dataset/, points3D.ply, *.json)"),
    matcher: str = typer.Option("auto", help="sequential | exhaustive | auto (exhaustive up to 60 images)"),
    max_images: int = typer.Option(None, "--max-images", help="use at most N images, evenly spaced over the run"),
    enhance: str = typer.Option("none", help="none | clahe | grayworld: pre-enhancement for feature extraction only"),
    use_priors: bool = typer.Option(False, "--use-priors", help="dataset positions as pose priors in mapping"),
    mapper: str = typer.Option("auto", "--mapper", help="auto (global from 1,000 images on, else incremental) | "
                               "incremental | global (pycolmap's global SfM: faster on long runs)"),
    min_registered: float = typer.Option(0.5, "--min-registered", help="fail below this registered fraction"),
    allow_split: bool = typer.Option(False, "--allow-split", help="keep the largest model when the mapper splits"),
    overlap: int = typer.Option(8, help="sequential matching window (frames)"),
    guided_matching: bool = typer.Option(False, "--guided-matching", help="match each verified pair again under its "
                                         "geometry (COLMAP's guided matching: about 2x the inliers in haze)"),
    loop_closure: bool = typer.Option(True, "--loop-closure/--no-loop-closure",
                                      help="sequential: add pairs of spatial neighbours from the prior positions"),
    max_image_size: int = typer.Option(1600, "--max-image-size", help="SIFT on images downscaled to this size"),
    max_num_features: int = typer.Option(8192, "--max-num-features"),
    sift: str = typer.Option("default", "--sift", help="default | dsp (domain-size pooling) | affine (affine shape) | "
                             "dsp+affine: COLMAP's SIFT variants"),
    refine_intrinsics: bool = typer.Option(False, "--refine-intrinsics", help="refine focal and distortion in BA"),
    intrinsics: str = typer.Option("dataset", "--intrinsics", help="dataset | auto: no usable calibration; estimate "
                                   "one (focal prior 1.2·max(w, h), --camera-model) in bundle adjustment and write it "
                                   "to RECON/dataset/dataset.json"),
    intrinsics_tolerance: float = typer.Option(0.15, "--intrinsics-tolerance",
                                               help="fail when bundle adjustment with a free focal length moves fx "
                                               "by more than this fraction (inf: never fail, to keep a real "
                                               "calibration on a run that hardly constrains the focal length; "
                                               "report.json still records the drift)"),
    intrinsics_min_gain: float = typer.Option(0.05, "--intrinsics-min-gain",
                                              help="... and only when the free focal length fits the images at "
                                              "least this much better (a smaller gain: the run does not determine "
                                              "fx; the model is kept with a warning)"),
    camera_model: str = typer.Option("RADIAL", "--camera-model", help="with --intrinsics auto: RADIAL (f, k1, k2) | "
                                     "SIMPLE_RADIAL (f, k) | OPENCV (fx, fy, k1, k2, p1, p2) | "
                                     "OPENCV_FISHEYE (fx, fy, k1..k4: wide-angle / fisheye lenses)"),
    align_max_error: float = typer.Option(None, "--align-max-error",
                                          help="alignment inlier threshold in dataset units (default: from the data)"),
    align_orientations: bool = typer.Option(True, "--align-orientations/--no-align-orientations",
                                            help="use the dataset's orientations (compass) in the USBL alignment; "
                                            "--no-align-orientations aligns on positions alone (a compass that "
                                            "disagrees with the camera)"),
    drop_bad_frames: bool = typer.Option(False, "--drop-bad-frames", help="leave out blank/duplicated frames"),
    image_link: str = typer.Option("symlink", "--image-link", help="symlink | hardlink | copy for dataset/images"),
    threads: int = typer.Option(-1, "--threads", help="CPU threads (-1: all)"),
    seed: int = typer.Option(0, "--seed"),
    max_tries: int = typer.Option(4, "--max-tries", help="a model that fails a check is mapped again with the next "
                                  "mapper seed, up to this many tries; the error names the likely cause"),
    try_budget: float = typer.Option(None, "--try-budget", help="seconds after which no new try starts"),
    max_track_z: float = typer.Option(None, "--max-track-z", help="fail a model when a tenth of its aligned centres lie "
                                      "more than this many USBL / altimeter sigmas from the track (default: report "
                                      "only)"),
    prior_ba: bool = typer.Option(True, "--prior-ba/--no-prior-ba", help="after the alignment, bundle-adjust with "
                                  "the dataset's poses as priors weighted by their sigmas (USBL / altimeter / compass; "
                                  "needs --align-orientations)"),
    track_seed: bool = typer.Option(True, "--track-seed/--no-track-seed", help="when the mapper's model is too "
                                    "small or split, map the run from the track: images at their dataset poses, "
                                    "points triangulated, adjusted with the priors"),
    verbose: bool = typer.Option(False, "--verbose", help="show COLMAP's log"),
    overwrite: bool = typer.Option(False, "--overwrite", help="use an --out made from other inputs/options (its "
                                   "cached steps are reused where they still apply)"),
) -> None:
    """Register a run with pycolmap (SIFT, matching, incremental or global mapping) and align it to poses.csv."""
    from dataclasses import fields

    from nvsaug.recon.pipeline import ReconConfig, load_report, main

    given = locals()   # every option named as its ReconConfig field, but --threads and --try-budget
    conf = ReconConfig(**{f.name: given[f.name] for f in fields(ReconConfig) if f.name in given},
                       num_threads=threads, try_budget_s=try_budget)
    main(conf, dataset, out, overwrite=overwrite)  # errors: the one boundary in nvsaug.cli (one line, exit 2)
    r = load_report(out)
    a = r["alignment"]["residual_inliers"]
    typer.echo(f"registered {r['registered']}/{r['images_used']}  points {r['points']}  "
               f"reproj {r['mean_reprojection_error_px']:.3f} px  align rmse {a['rmse']:.4g} "
               f"median {a['median']:.4g} max {a['max']:.4g}  ({r['alignment']['num_inliers']} inliers)")


def register(app: typer.Typer) -> None:
    app.command("recon")(recon)
