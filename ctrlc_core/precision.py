"""Which precision can run here: the bf16 fast path where the hardware has it, fp32 otherwise.

bfloat16 on a CPU is fast only where oneDNN has bf16 kernels: AVX-512 (BW, VL, DQ; native
``avx512_bf16`` or AMX make it faster still) or ``avx_ne_convert``. Elsewhere (an AVX2-only
laptop or server) the bf16 convolutions raise ``mkldnn_reorder_conv2d_weight: bf16 path needs
...`` and plain bf16 autocast is emulated on one core, about 100x slower than fp32. So a
requested ``bf16`` or ``mixed`` runs as ``fp32`` there, with a one-line note, and results report
the precision that actually ran.

The answer is found once per process and device type (:func:`bf16_support`): torch's own
capability query (``torch.ops.mkldnn._is_mkldnn_bf16_supported``, the test behind that error),
then a tiny probe (a bf16 convolution and a bf16 matrix product) that must run. CUDA asks
``torch.cuda.is_bf16_supported()``.

``CTRLC_BF16=off`` forces the unsupported branch (tests use it on every machine), ``on`` skips
the check (at your own risk), ``auto`` (default) checks.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass

BF16_ENV = "CTRLC_BF16"
BF16_PRECISIONS = ("bf16", "mixed")


@dataclass(frozen=True)
class Bf16Support:
    """ok: the bf16 fast path runs on this device; reason: one line saying why not (or what ran)."""

    ok: bool
    reason: str


class PrecisionError(ValueError):
    """A precision request that cannot be read (one line)."""


def _env_mode() -> str:
    mode = os.environ.get(BF16_ENV, "auto").strip().lower() or "auto"
    if mode not in ("auto", "on", "off"):
        raise PrecisionError(f"{BF16_ENV} must be auto, on or off, got {mode!r}")
    return mode


@functools.cache
def _probe(device_type: str) -> Bf16Support:
    import torch

    if device_type == "cuda":  # native bf16 only (Ampere and later): emulated bf16 is slower than fp32
        if torch.cuda.is_available() and torch.cuda.is_bf16_supported(including_emulation=False):
            return Bf16Support(True, "CUDA device supports bfloat16")
        return Bf16Support(False, "this CUDA device has no native bfloat16 (needs compute capability 8.0+)")
    if device_type != "cpu":
        return Bf16Support(False, f"bf16 is not checked on device {device_type!r}")
    try:
        native = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except Exception:  # an older or stripped build: the probe decides
        native = True
    if not native:
        return Bf16Support(False, "this CPU has no bf16 kernels (needs AVX-512 BW/VL/DQ or AVX-NE-CONVERT; "
                                  f"torch reports {torch.backends.cpu.get_cpu_capability()})")
    try:
        with torch.inference_mode():
            x = torch.ones(1, 8, 4, 4, dtype=torch.bfloat16)
            torch.nn.functional.conv2d(x, torch.ones(8, 8, 3, 3, dtype=torch.bfloat16), padding=1)
            torch.ones(4, 8, dtype=torch.bfloat16) @ torch.ones(8, 4, dtype=torch.bfloat16)
    except RuntimeError as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        return Bf16Support(False, f"a bf16 probe failed on this CPU ({first})")
    return Bf16Support(True, f"CPU bf16 kernels available ({torch.backends.cpu.get_cpu_capability()})")


def bf16_support(device_type: str = "cpu") -> Bf16Support:
    """Whether the bf16 fast path runs on ``device_type`` ("cpu" or "cuda"), found once per
    process (``CTRLC_BF16`` overrides, see the module doc)."""
    mode = _env_mode()
    if mode == "off":
        return Bf16Support(False, f"bf16 disabled by {BF16_ENV}=off")
    if mode == "on":
        return Bf16Support(True, f"bf16 forced by {BF16_ENV}=on")
    return _probe(device_type)


def resolve_precision(requested: str, device_type: str = "cpu") -> tuple[str, str | None]:
    """The precision that will run for a ``requested`` one -> (precision, note): ``bf16`` and
    ``mixed`` become ``fp32`` where :func:`bf16_support` says no, with a one-line note; else
    (requested, None). Raises :class:`PrecisionError` for a bad ``CTRLC_BF16``."""
    if requested not in BF16_PRECISIONS:
        return requested, None
    support = bf16_support(device_type)
    if support.ok:
        return requested, None
    return "fp32", f"precision {requested} runs as fp32 here: {support.reason}"


__all__ = ["BF16_ENV", "BF16_PRECISIONS", "Bf16Support", "PrecisionError", "bf16_support", "resolve_precision"]
