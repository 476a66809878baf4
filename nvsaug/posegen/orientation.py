"""Orientation policies of generated poses: keep the source rotation, re-aim at the structure, or perturb it.

A policy spec is one name or a mixture ``name:share,name:share`` (shares are normalised), e.g.
``keep``, ``aim``, ``perturb`` or ``keep:0.3,aim:0.4,perturb:0.3``. For a source camera with centre ``c``,
rotation ``R_wc``, optical axis ``a = R_wc·e_z`` and measured standoff ``d`` (median z-depth of its probe rays),
a candidate moved to ``c'`` gets:

- ``keep``:    ``R' = R_wc`` (the paper's rule);
- ``aim``:     ``R' = look_at(c', p)`` with ``p = c + d·a``, the structure point the source view was centred
  on, and the roll level (camera x horizontal, camera y pointing down); a source without a standoff, or a view
  straight up or down, keeps ``R_wc`` and is recorded as ``keep``;
- ``perturb``: ``R' = R_wc·R_x(α)·R_y(β)·R_z(γ)`` with ``α, β, γ ~ N(0, σ²)`` drawn independently (camera axes,
  ``σ = rotation_deg``).

A mixture assigns the policies to the candidates in exact shares (largest remainder, then a seeded shuffle).
The rotation applied is recorded as the rotation vector of ``R_wcᵀ·R'`` in the source camera frame (degrees).
"""

from __future__ import annotations

import re

import numpy as np

from nvsaug.errors import ConfigError
from nvsaug.geometry import look_at, matrix_to_quat, quat_to_rotvec
from scipy.spatial.transform import Rotation

POLICIES = ("keep", "aim", "perturb")
#: the default of posegen and render-views: the source rotation (the paper's rule). Measured on both kinds of run with
#: D4's field trained on two runs (benchmarks/paper.py, docs/results.md), keep beat keep:0.5,aim:0.5 on both
DEFAULT_ORIENTATION = "keep"


def policy_tag(spec: str) -> str:
    """A file-name-safe tag of a policy spec: ``keep`` → ``keep``, ``keep:0.5,aim:0.5`` → ``keep05aim05``."""
    return re.sub(r"[^a-z0-9]", "", str(spec).lower())


def parse_mixture(spec: str) -> dict[str, float]:
    """``"keep:0.3,aim:0.7"`` → ``{"keep": 0.3, "aim": 0.7}`` (normalised); ``"aim"`` → ``{"aim": 1.0}``."""
    out: dict[str, float] = {}
    for part in (p.strip() for p in str(spec).split(",")):
        if not part:
            continue
        name, _, share = part.partition(":")
        name = name.strip().lower()
        if name not in POLICIES:
            raise ConfigError(f"--orientation: unknown policy {name!r} in {spec!r}; choose from "
                              f"{', '.join(POLICIES)} or a mixture such as keep:0.5,aim:0.5")
        try:
            w = float(share) if share else 1.0
        except ValueError:
            raise ConfigError(f"--orientation: share of {name!r} must be a number, got {share!r}") from None
        if not np.isfinite(w) or w < 0:
            raise ConfigError(f"--orientation: share of {name!r} must be >= 0, got {w}")
        out[name] = out.get(name, 0.0) + w
    total = sum(out.values())
    if not out or total <= 0:
        raise ConfigError(f"--orientation: no policy with a positive share in {spec!r}")
    return {k: v / total for k, v in out.items() if v > 0}


def assign(mixture: dict[str, float], n: int, rng: np.random.Generator) -> np.ndarray:
    """One policy name per candidate, in the mixture's exact shares (largest remainder), seeded order."""
    names = list(mixture)
    want = np.array([mixture[k] * n for k in names])
    counts = np.floor(want).astype(int)
    rest = n - int(counts.sum())
    if rest > 0:
        counts[np.argsort(-(want - counts), kind="stable")[:rest]] += 1
    labels = np.repeat(np.array(names, dtype=object), counts)
    return labels[rng.permutation(n)] if n else labels


def aim_rotation(centre: np.ndarray, target: np.ndarray) -> np.ndarray | None:
    """Camera-to-world rotation at ``centre`` looking at ``target`` with a level roll; None when undefined
    (target at the centre, or straight up / down)."""
    v = np.asarray(target, float) - np.asarray(centre, float)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n < 1e-9 or np.linalg.norm(np.cross(v / n, [0.0, 0.0, 1.0])) < 1e-6:
        return None
    return look_at(centre, target)[:3, :3]


def perturbation(sigma_deg: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` rotations ``R_x(α)·R_y(β)·R_z(γ)`` (camera axes), each angle ``~ N(0, σ²)``; (n, 3, 3)."""
    ang = rng.normal(0.0, np.deg2rad(sigma_deg), size=(n, 3))
    return Rotation.from_euler("XYZ", ang).as_matrix().reshape(n, 3, 3)


def applied_rotvec_deg(R_src: np.ndarray, R_new: np.ndarray) -> np.ndarray:
    """Rotation vector (degrees, source camera frame) of ``R_srcᵀ·R_new``; (n, 3)."""
    D = np.einsum("nji,njk->nik", R_src, R_new)
    return np.rad2deg(quat_to_rotvec(matrix_to_quat(D))).reshape(-1, 3)


def orient(policies: np.ndarray, R_src: np.ndarray, centres: np.ndarray, targets: np.ndarray,
           sigma_deg: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Final rotations (n, 3, 3) and applied policy names (n,) of candidates at ``centres``.

    ``targets`` (n, 3) is each source's aim point (NaN where its standoff is unknown)."""
    R = np.array(R_src, float, copy=True).reshape(-1, 3, 3)
    applied = np.array(policies, dtype=object, copy=True)
    pert = np.flatnonzero(applied == "perturb")
    if len(pert):
        R[pert] = np.einsum("nij,njk->nik", R[pert], perturbation(sigma_deg, len(pert), rng))
    for i in np.flatnonzero(applied == "aim"):
        Ra = aim_rotation(centres[i], targets[i]) if np.all(np.isfinite(targets[i])) else None
        if Ra is None:
            applied[i] = "keep"
        else:
            R[i] = Ra
    return R, applied
