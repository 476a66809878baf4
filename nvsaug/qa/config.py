"""QA settings and the thresholds of the verdict (all stated in the report)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field


@dataclass
class Thresholds:
    """Verdict thresholds. A check that misses its threshold is ``warn`` or ``fail`` (see ``severity``)."""

    # registration / alignment (from RECON)
    min_registered_fraction: float = 0.90      # fail below
    max_reprojection_error_px: float = 1.5     # warn above
    max_alignment_rmse_m: float = 0.5          # fail above: USBL-to-SfM residual RMSE
    max_outlier_fraction: float = 0.10         # warn above: frames whose residual is an outlier
    # fidelity (field renders at held-out real frames)
    min_median_psnr_db: float = 18.0           # fail below
    min_median_ssim: float = 0.50              # warn below
    max_median_lpips: float = 0.40             # warn above (only when LPIPS is computed)
    # image statistics, generated vs real (differences of dataset means)
    max_brightness_gap: float = 0.08           # warn above: |mean Y_gen − mean Y_real|, Y in [0, 1]
    max_contrast_ratio_gap: float = 0.35       # warn above: |std Y_gen / std Y_real − 1|
    min_sharpness_ratio: float = 0.35          # warn below: median sharpness gen / real
    max_cast_gap: float = 6.0                  # warn above: |(a*, b*)_gen − (a*, b*)_real| (Lab units)
    # flags
    max_flagged_fraction_generated: float = 0.10  # fail above: share of generated images with a flag
    max_blurred_fraction_camera: float = 0.10     # warn above: share of camera frames flagged blurred


@dataclass
class FlagConfig:
    """Per-image flag rules (each flag in the report carries its rule and value)."""

    min_trust: float = 0.45              # generated: per-image trust column below → low_trust, "likely below 20 dB":
                                         #   of 952 scored views (benchmarks/trust_grid.py: field.py's seven moved
                                         #   cases, the pillar with two field seeds, paper.py's D4 of both kinds),
                                         #   12 of the 19 below 0.45 were < 20 dB (none of the 4 below 0.35) and 2
                                         #   of the 928 at ≥ 0.5
    unconfirmed_trust: float = 0.5       # generated: trust below this (and ≥ min_trust) is counted as unconfirmed,
                                         #   not flagged: what render-views --min-trust 0.5 leaves out
    min_confidence: float = 0.3          # generated: per-image confidence column below → low confidence
                                         #   (used only when the dataset has no trust column)
    min_accumulation: float = 0.2        # generated: mean accumulated opacity below → near-empty render
    min_contrast: float = 0.02           # any image: std of luma below → near-empty / flat image
    max_depth_spread: float = 0.25       # generated: relative depth spread σ_d/d above → floaters
    max_floater_share: float = 0.2       # generated: the generator's per-image floater column (near AND unconfirmed,
                                         #   nvsaug.render.trust) above → floaters. Of 1,660 scored views
                                         #   (benchmarks/trust_tiers.py), none of the 261 at 0.02–0.2 was < 20 dB,
                                         #   and all 3 above 0.2 were; a camera inside a fog wall gives ≈ 1
    floater_near_fraction: float = 0.02  # render: share of confident pixels nearer than
    floater_depth_ratio: float = 0.5     #   this × the median depth → floaters
    blur_ratio: float = 0.35             # camera: sharpness below this × the dataset median → blurred
    duplicate_max_hamming: int = 2       # pHash distance ≤ this within a dataset → duplicate candidates,
    duplicate_max_mad: float = 0.5       #   confirmed when the 32×24 luma thumbnails differ by ≤ this
                                         #   (mean |Δ|, grey levels): slow-moving neighbours stay apart


@dataclass
class QAConfig:
    """``nvsaug qa`` settings. Images are resampled (area) before statistics so datasets compare."""

    stats_width: int = 256                # images → stats_width × (width·aspect of the first dataset), smaller
    #                                       where a dataset would be upsampled (analysis.stats_size)
    max_images_per_dataset: int = 0       # 0 = all images (stats, hashes, blur); else an even subsample
    fidelity_max_frames: int = 24         # held-out real frames rendered (evenly spaced)
    fidelity_width: int = 320             # render width for fidelity (height keeps the camera aspect)
    psnr_cap_db: float = 100.0            # PSNR of identical images
    lpips_weights: str | None = None      # LPIPS weights file; None → "not computed: no weights"
    field_check_max_frames: int = 8       # generated poses re-rendered when their dataset has no confidence
    field_check_width: int = 96
    standoff_grid: int = 8                # z-buffer cells per image side for point-cloud standoff
    standoff_window: float = 0.5          # central fraction of the image used for standoff
    visibility_max_cameras: int = 400     # per dataset, for "seen only by generated views"
    visibility_max_points: int = 40000
    visibility_max_range_m: float = 15.0
    outlier_min_m: float = 0.5            # residual outlier: > max(this, median + 3·1.4826·MAD)
    thumb_width: int = 220
    plot_dpi: int = 80
    embed_images: bool = False            # True: inline PNGs as base64 in report.html
    max_flags_listed: int = 300           # HTML lists at most this many (report.json has all)
    flags: FlagConfig = field(default_factory=FlagConfig)
    thresholds: Thresholds = field(default_factory=Thresholds)

    def to_dict(self) -> dict:
        return asdict(self)
