"""What ``ctrlc colmap`` writes, decided before anything is written: :func:`plan_priors`
estimates every image (``priors.estimate_image_prior``) and chooses, per camera and per image,
the focal and gravity priors to write and those to keep."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .database import DatabaseImage
from . import conventions as cv
from .priors import ImagePrior, camera_focal_priors, estimate_image_prior, refocused


@dataclass
class PriorPlan:
    """priors: one :class:`ImagePrior` per database image, in order (those of a camera whose
    focal is written carry that focal and the gravity that follows from it). gravity:
    {image_id: (3,)} and focal: {camera_id: px} to write; replace_gravity: image ids whose
    existing gravity is replaced without ``overwrite`` (COLMAP's axis gravity from the file's
    EXIF tag, or this run's own import). kept_gravity / kept_focal: ids whose existing prior
    stays; low_confidence: image ids below ``min_confidence`` (nothing written for them); failed:
    image ids without an estimate."""

    priors: list[ImagePrior]
    gravity: dict[int, np.ndarray] = field(default_factory=dict)
    focal: dict[int, float] = field(default_factory=dict)
    focal_source: dict[int, str] = field(default_factory=dict)
    replace_gravity: list[int] = field(default_factory=list)
    kept_gravity: list[int] = field(default_factory=list)
    kept_focal: list[int] = field(default_factory=list)
    low_confidence: list[int] = field(default_factory=list)
    failed: list[int] = field(default_factory=list)

    @property
    def sideways(self) -> list[ImagePrior]:
        return [p for p in self.priors if p.sideways]


def exif_axis_gravity(existing: np.ndarray | None, tag: int | None) -> bool:
    """Whether a gravity prior in the database is just COLMAP's reading of the file's EXIF
    orientation tag (``GravityFromExifOrientation``: one of the image axes), not a measurement."""
    g = None if tag is None else cv.gravity_from_exif_orientation(tag)
    return existing is not None and g is not None and bool(np.allclose(existing, g, atol=1e-9))


def plan_priors(images: Sequence[DatabaseImage], image_dir: str | Path, calibrator, overwrite: bool = False,
                min_confidence: float = 0.0, fresh: bool = False, use_orientation: bool = True, exif: bool = True,
                progress: Callable[[ImagePrior], None] | None = None) -> PriorPlan:
    """Estimate each image of ``images`` (files under ``image_dir``) and plan the writes.

    A camera with ``has_prior_focal`` keeps its focal unless ``overwrite``, and its images are
    then estimated with that focal (rotation only); ``fresh`` (this run imported the database)
    with ``exif=False``: the EXIF focal COLMAP's import marked as a prior is not kept. A camera
    whose focal is written gets the median of its images' focals, and each of its images the
    gravity that follows from that focal. An image whose pose prior has a gravity keeps it unless
    ``overwrite``, ``fresh``, or it is COLMAP's axis gravity from the file's own EXIF tag
    (:func:`exif_axis_gravity`); that gravity still turns the image upright first. Images under
    ``min_confidence`` get no gravity and do not vote for their camera's focal.
    ``use_orientation=False``: no quarter turn before estimating. ``progress`` runs after each image.
    """
    image_dir = Path(image_dir)
    keeps_focal = {im.camera_id: im.has_prior_focal and not overwrite and (exif or not fresh) for im in images}
    priors = []
    for im in images:
        known = im.focal_px if keeps_focal[im.camera_id] else None
        prior = estimate_image_prior(image_dir / im.name, calibrator, im.image_id, im.name, im.camera_id,
                                     (im.width, im.height), im.gravity, known, use_orientation)
        priors.append(prior)
        if progress is not None:
            progress(prior)
    plan = PriorPlan(priors)
    low = {p.image_id for p in priors if p.ok and p.confidence is not None and p.confidence < min_confidence}
    for camera_id, (f, source, _) in camera_focal_priors([p for p in priors if p.ok and p.image_id not in low]).items():
        if keeps_focal[camera_id]:
            plan.kept_focal.append(camera_id)
        else:
            plan.focal[camera_id], plan.focal_source[camera_id] = f, source
    plan.priors = priors = [refocused(p, plan.focal[p.camera_id], plan.focal_source[p.camera_id])
                            if p.ok and p.camera_id in plan.focal else p for p in priors]
    by_id = {im.image_id: im for im in images}
    for p in priors:
        existing = by_id[p.image_id].gravity
        if not p.ok:
            plan.failed.append(p.image_id)
        elif p.image_id in low:
            plan.low_confidence.append(p.image_id)
        elif existing is not None and not (overwrite or fresh or exif_axis_gravity(existing, p.exif_tag)):
            plan.kept_gravity.append(p.image_id)
        else:
            plan.gravity[p.image_id] = p.gravity / np.linalg.norm(p.gravity)
            if existing is not None and not overwrite:
                plan.replace_gravity.append(p.image_id)
    return plan
