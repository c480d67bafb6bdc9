"""``method="auto"``: the classical estimator and the network combined into one answer per image.

The policy, chosen by measurement (``bench/tune_auto.py``, docs/BENCHMARKS.md "--method auto"):
the classical estimator answers every image whose segments it can use; the network (with its
line-score refinement) answers where the classical estimator finds too few segments
(``too_few_lines``). On York Urban train and on crops of all 119 shared panoramas (the 15 that
validate the shipped network apart: it never trained on them), the shipped network, refined or
not, was behind the classical estimator on every status but ``too_few_lines`` (on the 9
``focal_unresolved`` images of 349, by 1.5 points), and handing it the images below any
confidence threshold tried lost on the crops; so with today's network the
classical answer is kept wherever it exists, and the network costs nothing there (it runs only
when it answers). A better network changes the measurement, not the code: ``network_statuses``
says where it answers.

A file's usable EXIF focal centres the classical estimator's FoV prior and is the focal of the
network's answers (``calibrate.build_calibrator``; ``exif_prior=False`` turns both off).

Both routes share one image load; the network (and torch) loads only when an image needs it. The result's ``method`` says what answered
(``auto:classical``, ``auto:network``); its ``confidence`` is that route's, in [0, 1], defined the
same way for both (the segment evidence of the answer's zenith and horizontal VPs times a focal
factor: ``classical.result.confidence_from_evidence``, ``network_calibrator.line_score_confidence``);
``extras["auto"]`` holds the route, why, and each candidate that ran.
"""

from __future__ import annotations

from collections.abc import Sequence

from .calibrate import ClassicalCalibrator
from .calibration import Calibration, KnownFocal
from .preprocess import PreprocessOptions

NETWORK_STATUSES = ("too_few_lines",)  # classical statuses where the network answers instead


def choose(classical_status: str, network_available: bool, network_statuses: Sequence[str] = NETWORK_STATUSES) -> str:
    """"classical" or "network": the route whose answer auto keeps for one image."""
    return "network" if network_available and classical_status in network_statuses else "classical"


def _candidate(cal: Calibration) -> dict:
    return {"method": cal.method, "status": cal.status, "confidence": cal.confidence, "pitch_deg": cal.pitch_deg,
            "roll_deg": cal.roll_deg, "vfov_deg": cal.vfov_deg, "horizon_px": [list(map(float, p)) for p in cal.horizon_px]}


class AutoCalibrator:
    """The auto route behind the interface of ``Calibrator`` (``options``, ``prepare``,
    ``calibrate_prepared``, ``calibrate``). ``network``: a ``network_calibrator.Calibrator``
    (build it with ``refine=True``); or ``make_network``: a function that builds one when an image
    first needs it (so that the images the classical estimator answers never load torch or the
    weights); neither: auto is the classical estimator alone. ``exif_prior``: the classical
    estimator's FoV prior from a file's EXIF focal (``calibrate.classical_calibrate``)."""

    method = "auto"

    def __init__(self, network=None, options: PreprocessOptions | None = None, focal: KnownFocal | None = None,
                 network_statuses: Sequence[str] = NETWORK_STATUSES, make_network=None, checkpoint: str | None = None,
                 exif_prior: bool = True):
        self._network, self._make_network = network, make_network
        self.options = options or PreprocessOptions()
        self.classical = ClassicalCalibrator(self.options, focal=focal, exif_prior=exif_prior)
        self.focal = focal
        self.network_statuses = tuple(network_statuses)
        self.checkpoint = checkpoint or getattr(network, "checkpoint", None)

    @property
    def has_network(self) -> bool:
        return self._network is not None or self._make_network is not None

    @property
    def network(self):
        """The network calibrator, built on first use."""
        if self._network is None and self._make_network is not None:
            self._network, self._make_network = self._make_network(), None
        return self._network

    @property
    def precision(self) -> str | None:
        """What the network ran in (None: it has not run)."""
        return getattr(self._network, "precision", None)

    def prepare(self, image):
        """One image loaded (a ``LoadedImage``); its segments are detected once per route that runs."""
        return self.classical.prepare(image)

    def calibrate_prepared(self, prepared: Sequence) -> list[Calibration]:
        answers = self.classical.calibrate_prepared(prepared)
        ask = [i for i, cal in enumerate(answers) if choose(cal.status, self.has_network, self.network_statuses) == "network"]
        network_answers = {}
        if ask:
            net = self.network
            network_answers = dict(zip(ask, net.calibrate_prepared([net.prepare(prepared[i]) for i in ask])))
        out = []
        for i, classical in enumerate(answers):
            network = network_answers.get(i)
            chosen = network if network is not None else classical
            why = (f"the classical estimator: {classical.status}; the network answered" if network is not None else
                   f"the classical estimator answered ({classical.status})" + ("" if self.has_network else "; no network weights"))
            chosen.extras["auto"] = {"route": "network" if network is not None else "classical", "why": why,
                                     "candidates": {"classical": _candidate(classical),
                                                    **({"network": _candidate(network)} if network is not None else {})}}
            chosen.method = f"auto:{'network' if network is not None else 'classical'}"
            out.append(chosen)
        return out

    def calibrate(self, image) -> Calibration:
        return self.calibrate_prepared([self.prepare(image)])[0]


__all__ = ["AutoCalibrator", "NETWORK_STATUSES", "choose"]
