"""Typed configuration of the field and its training (``FieldConfig``) and the named presets.

Presets (``--preset``):

* ``cpu-fast``    — small cache-resident hash tables (2^15 entries/level, 12 levels; the finest level's cell is half
  a training pixel at the scene's median range, see ``max_resolution``), 64³ occupancy
  grid, 2048 rays/iter, 32 fine samples/ray: trains in minutes on 2 CPU cores.
* ``cpu-quality`` — 16 levels, 2^16 entries, 96³ grid, 4096 rays, 48 samples.
* ``gpu``         — nerfacto-like sizes (16 levels, 2^19 entries), 8192 rays, 64 samples.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from nvsaug.errors import ConfigError


@dataclass
class FieldConfig:
    # --- hash-grid encoding -------------------------------------------------------------
    levels: int = 12
    features_per_level: int = 2
    log2_table_size: int = 15
    base_resolution: int = 16
    max_resolution: int | None = None  # finest level (cells across the contracted grid); None: from the data, a
    #                                    cell = half a training pixel at the median keypoint range (trainer.finest_resolution)
    # --- MLPs -----------------------------------------------------------------------------
    hidden_dim: int = 64
    geo_feat_dim: int = 15
    colour_hidden_dim: int = 64
    colour_layers: int = 2
    sh_degree: int = 4            # 4 → 16 coefficients (degrees 0..3)
    # per-image appearance code into the colour MLP (nerfacto's; renders use the trained images' mean). Off by
    # default: one mapping run changes between frames by exposure and lamp, which the exposure gain and the lamp
    # model hold; the code took up what the water and the lamp do with range instead (synthetic pillar at equal
    # work: held-out 32.63 → 33.46 dB, moved mean 25.65 → 25.97 without it). Runs over changing daylight: 8
    appearance_dim: int = 0
    # --- scene -----------------------------------------------------------------------------
    bounds_percentile: float = 1.0   # robust bounds of the sparse points (percent cut on each side)
    bounds_margin: float = 0.1       # fraction added to the bounding box half-size
    default_far_m: float = 5.0       # without sparse points: cameras' box grown by this many metres
    camera_margin_m: float = 0.75    # with sparse points: the box holds the cameras ± this (posegen's moves)
    near_m: float = 0.05
    far_normalised: float = 1000.0   # far end of rays in normalised units (contraction maps ∞ → |x|=2)
    # --- sampling ----------------------------------------------------------------------------
    grid_resolution: int = 64        # occupancy grid over the contracted cube [-2, 2]³
    grid_update_every: int = 16
    grid_warmup_steps: int = 256     # before this: all cells updated every grid_update_every // 2 steps
    grid_decay: float = 0.95
    grid_density_threshold: float = 0.01  # occupied if σ·Δt_min > threshold
    coarse_steps_inner: int = 128    # candidate steps across the [-1, 1] box (Δt_min = 2√3 / this)
    cone_angle: float = 1.0 / 128    # Δt grows as t·cone_angle beyond Δt_min (exponential stepping)
    fine_samples: int = 32           # resampled samples per ray (the trained/rendered ones)
    termination_T: float = 1e-3      # early ray termination when transmittance falls below this
    # --- medium (SeaThru-NeRF style) -------------------------------------------------------------
    water_medium: bool = True        # the default underwater (--no-water: plain field + background colour)
    medium_lr: float = 1e-2          # Adam lr of the medium's 9 parameters (decayed like the field's)
    medium_init_sigma: float = 0.1   # σ_attn = σ_bs at the start, 1/m; c_bs starts at the data's veiling light
    medium_start: int = 100          # the medium's parameters are frozen before this step
    # per-image exposure: the rendered pixel × g_j = exp(e_j) (one per training image, 0 at the start, learned
    # at medium_lr from medium_start); renders without an image use the training images' geometric mean. A camera's
    # auto-exposure or a lamp's drift scales the whole frame, water included; the appearance code reaches only the
    # object's colour, so without it the field paints opaque density into open water to follow the frames' gain
    exposure: bool = True
    # per-channel exposure gains (a camera's white balance drifting frame to frame); off (default): one gain per
    # frame, g_j = exp(mean_c e_jc) on all channels. RGB gains take up the colour cast that the water's per-channel
    # attenuation gives a frame at another range (synthetic pillar: R−G log-gain against frame depth −0.042/m,
    # r = −0.68). σ_attn stays near its start either way (0.10/m in red where the water has 0.32: over a run's ranges
    # the colour absorbs it); starting it at the true value gained only 0.15 dB at moved poses
    exposure_colour: bool = False
    # --- the vehicle's lamp (a light at the camera, nvsaug.render.lamp) ---------------------------------
    lamp: bool = True                # surface colour × (a + b·spot(φ)·(s_ref/s)²·e^{−σ_attn (s − s_ref)}); --no-lamp
    lamp_ref_m: float | None = None  # s_ref: None = the median keypoint range of the RECON (else 1 m)
    lamp_gamma: float = 2.2          # the frames' encoding: light adds in linear radiance (1 = linear frames)
    # per-point lamp share: the share m = b/(a+b) becomes sigmoid(logit m + δ(x)), δ a linear head on the geometry
    # features (0 at the start); a surface the lamp lights more than the scene's average (a pillar in front of a
    # daylit seabed) brightens faster as the camera nears it. Prior lamp_local_weight·Σ w_i δ_i² per ray pulls δ
    # to 0 where nothing else moves it; at 1e-4 it held every share within 0.3–0.6 on the pillar (moved mean
    # 25.56 dB), at 1e-6 they spread 0.01–0.96 (25.58, kept worst 22.3 dB), at 0 the worst view fell to 15.4 dB
    lamp_local: bool = True
    lamp_local_weight: float = 1e-6
    # the share b/(a+b) at the start: None = from the keypoints' brightness against range along their tracks, within
    # 0.02–0.5 (nvsaug.render.priors.estimate_lamp_share; the pillar with the lamps off: moved views nearer than
    # the run 26.5 dB at 0.5, 27.6 without the lamp model); a number fixes it
    lamp_share_init: float | None = None
    # --- training ----------------------------------------------------------------------------------
    rays_per_batch: int = 2048
    max_iters: int = 2000
    minutes: float | None = None
    # 3e-2 → 3e-3: at 1e-2 a cpu-fast run on the basin stays in a 'fog' state for hundreds of steps (≈ 25 dB,
    # every coarse candidate occupied); at 3e-2 the surfaces form within ~100 steps (31 dB at step 150)
    lr: float = 3e-2
    lr_final: float = 3e-3
    seed: int = 0
    image_max_width: int = 320       # images are downscaled to at most this width for training
    # robust loss (RobustNeRF)
    # mip-NeRF 360 distortion loss (nerfacto uses 0.002 in its own distance space); off by default. Demo basin, 3 min:
    # 0 → 32.04 dB / 0.865 held-out, novel-view depth spread 0.050 (another run: 0.17, fog); 5e-4 → 32.29 dB,
    # spread 0.017. But on benchmarks/field.py's basin (novel poses vs true renders) 5e-4 costs ≈ 3 dB
    # (29.75 vs 32.78 dB at 5 min): it squeezes the water's volumetric haze onto surfaces.
    distortion_weight: float = 0.0
    # sparse-point priors (nvsaug.render.priors; RECON inputs only): a share of each batch are rays through
    # keypoints, trained to put their weight within ±depth_band_rel of the point's range; free-space points on
    # [near, (1 − free_space_margin)·t*] are trained to hold no object density
    depth_weight: float = 0.02
    depth_band_rel: float = 0.05
    depth_rays_share: float = 0.125
    free_space_weight: float = 0.05
    free_space_margin: float = 0.15
    free_space_step_m: float = 0.05
    # with a water medium: object weight beyond the scene box (the contracted shell) costs this much per ray, so open
    # water beyond the structure stays the medium's (nvsaug.render.losses.beyond_box_weight)
    open_water_weight: float = 3e-4
    robust: bool = False
    patch_size: int = 8
    robust_quantile: float = 0.8
    robust_start: int = 200
    robust_patch_inlier: float = 0.6
    # bookkeeping
    checkpoint_every: int = 500
    keep_checkpoints: int = 2
    snapshot_minutes: tuple[float, ...] = ()  # also keep snapshots/min_<m>.pt once training time passes m
    eval_every: int = 250
    eval_max_width: int = 80
    final_eval_width: int = 160      # eval.json: held-out frames rendered at most this wide
    holdout_every: int = 8           # without splits/val.txt: every n-th image is held out
    device: str = "auto"
    inference_dtype: str = "auto"    # MLPs without gradients: auto (bf16 where the hardware has it) | float32
    # MLPs with gradients (training): auto (bf16 autocast on a CPU with native bf16; fp32 elsewhere, CUDA included)
    # | float32 | bfloat16. Parameters, Adam and the hash grid stay fp32 (nvsaug.render.field)
    train_dtype: str = "auto"
    use_fused: bool = True           # the C++/OpenMP hash-grid kernel on CPU (falls back to torch)
    threads: int = 2
    preset: str = "cpu-fast"

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "FieldConfig":
        known = {f.name for f in fields(FieldConfig)}
        unknown = set(d) - known
        if unknown:
            raise ConfigError(f"FieldConfig: unknown option(s) {sorted(unknown)}; known: {sorted(known)}")
        return FieldConfig(**d)


PRESETS: dict[str, dict] = {
    "cpu-fast": {},
    "cpu-quality": dict(levels=16, log2_table_size=16, grid_resolution=96,
                        rays_per_batch=4096, fine_samples=48, coarse_steps_inner=192, image_max_width=480),
    "gpu": dict(levels=16, log2_table_size=19, grid_resolution=128,
                rays_per_batch=8192, fine_samples=64, coarse_steps_inner=256, image_max_width=1920,
                max_iters=20000, lr=1e-2, lr_final=1e-3, use_fused=False, hidden_dim=64, appearance_dim=32,
                checkpoint_every=2000, eval_every=1000),
}


def preset(name: str, **overrides) -> FieldConfig:
    """``FieldConfig`` of a named preset, with ``overrides`` applied (``None`` values are ignored)."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    conf = replace(FieldConfig(), preset=name, **PRESETS[name])
    return replace(conf, **{k: v for k, v in overrides.items() if v is not None})
