"""What ``ctrlc colmap`` writes, decided before anything is written: :func:`plan_priors`
estimates every image (``priors.estimate_image_prior``) and chooses, per camera and per image,
the focal and gravity priors to write and those to keep."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .database import DatabaseImage
from .priors import ImagePrior, camera_focal_priors, estimate_image_prior


@dataclass
class PriorPlan:
    """priors: one :class:`ImagePrior` per database image, in order. gravity: {image_id: (3,)}
    and focal: {camera_id: px} to write. kept_gravity / kept_focal: ids whose existing prior
    stays (no ``overwrite``); low_confidence: image ids below ``min_confidence`` (nothing
    written for them); failed: image ids without an estimate."""

    priors: list[ImagePrior]
    gravity: dict[int, np.ndarray] = field(default_factory=dict)
    focal: dict[int, float] = field(default_factory=dict)
    focal_source: dict[int, str] = field(default_factory=dict)
    kept_gravity: list[int] = field(default_factory=list)
    kept_focal: list[int] = field(default_factory=list)
    low_confidence: list[int] = field(default_factory=list)
    failed: list[int] = field(default_factory=list)

    @property
    def sideways(self) -> list[ImagePrior]:
        return [p for p in self.priors if p.sideways]


def plan_priors(images: Sequence[DatabaseImage], image_dir: str | Path, calibrator, overwrite: bool = False,
                min_confidence: float = 0.0, fresh: bool = False, use_orientation: bool = True,
                progress: Callable[[ImagePrior], None] | None = None) -> PriorPlan:
    """Estimate each image of ``images`` (files under ``image_dir``) and plan the writes.

    A camera with ``has_prior_focal`` keeps its focal unless ``overwrite``, and its images are
    then estimated with that focal (rotation only); an image whose pose prior has a gravity keeps
    it unless ``overwrite`` (that gravity still turns the image upright first). ``fresh``: the
    database was imported by this run, so the gravity COLMAP's import wrote from EXIF tags is not
    a prior to keep. Images under ``min_confidence`` get no gravity and do not vote for their
    camera's focal. ``use_orientation=False``: no quarter turn from the orientation metadata
    before estimating. ``progress`` is called after each image.
    """
    image_dir = Path(image_dir)
    priors = []
    for im in images:
        known = im.focal_px if im.has_prior_focal and not overwrite else None
        prior = estimate_image_prior(image_dir / im.name, calibrator, im.image_id, im.name, im.camera_id,
                                     (im.width, im.height), im.gravity, known, use_orientation)
        priors.append(prior)
        if progress is not None:
            progress(prior)
    plan = PriorPlan(priors)
    by_id = {im.image_id: im for im in images}
    voters = []
    for p in priors:
        if not p.ok:
            plan.failed.append(p.image_id)
        elif p.confidence is not None and p.confidence < min_confidence:
            plan.low_confidence.append(p.image_id)
        elif by_id[p.image_id].gravity is not None and not (overwrite or fresh):
            plan.kept_gravity.append(p.image_id)
            voters.append(p)
        else:
            plan.gravity[p.image_id] = p.gravity / np.linalg.norm(p.gravity)
            voters.append(p)
    cameras = {im.camera_id: im for im in images}
    for camera_id, (f, source, _) in camera_focal_priors(voters).items():
        if cameras[camera_id].has_prior_focal and not overwrite:
            plan.kept_focal.append(camera_id)
        else:
            plan.focal[camera_id], plan.focal_source[camera_id] = f, source
    return plan
