"""Shared test helpers: where the optional shared data lives, and skips when it is absent."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def sigint_default() -> None:
    """``preexec_fn`` of a child that a test stops with SIGINT: a shell that runs the tests in the
    background without job control starts them with SIGINT ignored, which a child inherits (and
    Python then installs no KeyboardInterrupt handler)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def bf16_missing_reason() -> str | None:
    """Why this machine cannot run the bf16 fast path (``precision.bf16_support``), or None."""
    from ctrlc_core.precision import PrecisionError, bf16_support

    try:
        support = bf16_support("cpu")
    except PrecisionError as err:
        return str(err)
    return None if support.ok else support.reason


# bf16 NUMERIC tests (what bfloat16 computes) need the hardware; the fallback is tested everywhere.
requires_bf16 = pytest.mark.skipif(bf16_missing_reason() is not None,
                                   reason=f"no bf16 on this CPU: {bf16_missing_reason()}")


def shared_data_dir() -> Path:
    """``$CTRLC_SHARED_DATA`` or ``<repo>/../shared/data``."""
    return Path(os.environ.get("CTRLC_SHARED_DATA", REPO.parent / "shared" / "data"))


def shared_fixtures_dir() -> Path:
    """``$CTRLC_SHARED_FIXTURES`` or the ``fixtures`` folder beside the shared data."""
    default = shared_data_dir().parent / "fixtures"
    return Path(os.environ.get("CTRLC_SHARED_FIXTURES", default))


def _require(path: Path, what: str) -> Path:
    if not path.exists():
        pytest.skip(f"{what} not found at {path} (set CTRLC_SHARED_DATA / CTRLC_SHARED_FIXTURES)")
    return path


@pytest.fixture(scope="session")
def yud_dir() -> Path:
    return _require(shared_data_dir() / "yud_train" / "gt.csv", "York Urban training half").parent


@pytest.fixture(scope="session")
def panorama_dir() -> Path:
    return _require(shared_data_dir() / "panoramas" / "MANIFEST.tsv", "shared panoramas").parent


@pytest.fixture(scope="session")
def official_fixture_dir() -> Path:
    return _require(shared_fixtures_dir() / "official_ctrlc" / "README.md", "official CTRL-C fixtures").parent
