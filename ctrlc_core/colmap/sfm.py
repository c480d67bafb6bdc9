"""Structure-from-motion runs through pycolmap and their errors against known cameras: what
``bench/colmap_priors.py`` and ``tests/test_colmap.py`` measure priors with.

:func:`reconstruct` runs COLMAP's SIFT extraction, exhaustive matching and the incremental or the
global mapper on a database (priors are whatever the database holds). :func:`reconstruction_errors`
aligns the reconstruction to the true camera centres with a similarity (:func:`umeyama`, scale,
rotation, translation), then measures each registered image's gravity error (its camera's
gravity after the alignment against the true one) and its focal error.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .conventions import angle_deg
from .database import require_pycolmap

MAPPERS = ("incremental", "global")


def umeyama(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """The similarity ``target ≈ s R source + t`` minimising the squared error over (N, 3) point
    pairs, N >= 3 not collinear (Umeyama 1991) -> (s, R (3, 3) proper rotation, t (3,))."""
    src, dst = np.asarray(source, np.float64), np.asarray(target, np.float64)
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    cov = b.T @ a / len(src)
    u, sigma, vt = np.linalg.svd(cov)
    d = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[2, 2] = -1.0
    rot = u @ d @ vt
    var = (a ** 2).sum() / len(src)
    scale = float(np.trace(np.diag(sigma) @ d) / var)
    return scale, rot, mu_d - scale * rot @ mu_s


def reconstruct(database: str | Path, image_dir: str | Path, out_dir: str | Path, mapper: str = "incremental",
                use_gravity: bool = True, seed: int = 0, num_threads: int = -1):
    """Extract SIFT features, match exhaustively and map -> the largest reconstruction (a
    ``pycolmap.Reconstruction``) or None. ``mapper``: ``incremental`` (focal priors matter) or
    ``global`` (GLOMAP's; ``use_gravity``: its rotation averaging takes the gravity priors)."""
    pycolmap = require_pycolmap()
    if mapper not in MAPPERS:
        raise ValueError(f"mapper must be one of {MAPPERS}, got {mapper!r}")
    database, image_dir, out_dir = str(database), str(image_dir), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = num_threads
    extraction.use_gpu = False
    pycolmap.extract_features(database, image_dir, extraction_options=extraction)
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = num_threads
    matching.use_gpu = False
    pycolmap.match_exhaustive(database, matching_options=matching)
    if mapper == "incremental":
        options = pycolmap.IncrementalPipelineOptions()
        options.random_seed = seed
        options.num_threads = num_threads
        recs = pycolmap.incremental_mapping(database, image_dir, str(out_dir), options=options)
    else:
        options = pycolmap.GlobalPipelineOptions()
        options.random_seed = seed
        options.num_threads = num_threads
        options.mapper.rotation_averaging.use_gravity = bool(use_gravity)
        recs = pycolmap.global_mapping(database, image_dir, str(out_dir), options=options)
    if not recs:
        return None
    return max(recs.values(), key=lambda r: r.num_reg_images())


@dataclass
class ReconstructionErrors:
    """Errors of one reconstruction against the true cameras. gravity_deg / focal_rel: per
    registered image (the angle between the aligned and the true gravity; |f - f_true| / f_true).
    alignment_rms_m: RMS of the camera centres after the similarity. upright_deg: per registered
    image, the angle between its true gravity and the reconstruction's own world +y (COLMAP's
    down, ``GlobalMapperOptions.rotation_averaging.gravity_dir``) seen from that camera, with no
    alignment: small only where the mapper put the model upright (gravity priors)."""

    total: int
    registered: int
    gravity_deg: np.ndarray
    focal_rel: np.ndarray
    alignment_rms_m: float
    upright_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def summary(self) -> dict:
        med = lambda v: float(np.median(v)) if len(v) else None  # noqa: E731
        return {"registered": self.registered, "total": self.total,
                "gravity_deg_median": med(self.gravity_deg),
                "gravity_deg_max": float(np.max(self.gravity_deg)) if len(self.gravity_deg) else None,
                "focal_rel_median": med(self.focal_rel), "alignment_rms_m": self.alignment_rms_m,
                "upright_deg_median": med(self.upright_deg)}


def reconstruction_errors(reconstruction, truth: dict) -> ReconstructionErrors:
    """``truth``: {image name: ``multiview.ViewTruth``}. Needs 3 registered images for the
    alignment; with fewer, the gravity and focal errors are empty."""
    total = len(truth)
    if reconstruction is None:
        return ReconstructionErrors(total, 0, np.zeros(0), np.zeros(0), float("nan"))
    images = [im for im in reconstruction.images.values() if im.has_pose and im.name in truth]
    if len(images) < 3:
        return ReconstructionErrors(total, len(images), np.zeros(0), np.zeros(0), float("nan"))
    centres = np.array([im.projection_center() for im in images])
    true_centres = np.array([truth[im.name].position for im in images])
    s, rot, t = umeyama(centres, true_centres)
    rms = float(np.sqrt(np.mean(np.sum((s * centres @ rot.T + t - true_centres) ** 2, axis=1))))
    gravity_err, focal_err, upright_err = [], [], []
    for im in images:
        true = truth[im.name]
        r_rec = np.asarray(im.cam_from_world().rotation.matrix())
        g_world = rot.T @ np.array([0.0, 1.0, 0.0])  # the true world's gravity in the reconstruction's frame
        gravity_err.append(float(angle_deg(r_rec @ g_world, true.gravity)))
        upright_err.append(float(angle_deg(r_rec @ np.array([0.0, 1.0, 0.0]), true.gravity)))
        cam = reconstruction.cameras[im.camera_id]
        focal_err.append(abs(float(cam.mean_focal_length()) * true.width / cam.width - true.focal_px) / true.focal_px)
    return ReconstructionErrors(total, len(images), np.array(gravity_err), np.array(focal_err), rms, np.array(upright_err))
