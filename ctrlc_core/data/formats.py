"""Readers for ground-truth files of public datasets, converted to the project's conventions.

Every loader returns a list of ``ImageRecord``: an image path plus whatever ground truth the
format has, in normalized coordinates (``camera.py``). ``ImageRecord.has`` says which it is, and
the metrics use only what exists. Conversions go through ``ctrlc_core.camera``.

Formats: the official CTRL-C GSV/SUN360 lists (and folders written by our benchmark builder,
which use the same CSV), York Urban (our ``gt.csv`` and the original ``.mat`` layout), ECD
(``<n>.jpg`` + ``<n>hor.mat``), HLW (CSV of horizon endpoints) and plain folders of images.
"""

from __future__ import annotations

import csv
import glob
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import camera
from ..imageio import IMAGE_SUFFIXES, is_image_path, read_rgb  # noqa: F401 (IMAGE_SUFFIXES: part of this module's API)
from ..imageio import image_size as image_size_of


class DatasetFormatError(ValueError):
    """A ground-truth file that cannot be read; the message names the file."""


# York Urban directions live in a y-up camera frame; ours is y-down.
_YUD_TO_CAMERA = np.array([1.0, -1.0, 1.0])


@dataclass(frozen=True)
class YorkUrbanRecord:
    """One York Urban image: pixel intrinsics ``K`` (3, 3) with the true principal point, and unit
    3-D directions in OUR camera frame (x right, y down, z forward): ``zenith_dir`` (3,) and
    ``horizontal_dirs`` (2, 3), an exactly orthogonal Manhattan triple; and, where the database's
    non-orthogonal fit is available (``gt_nonorthogonal.csv``, ``*GroundTruthVP_CamParams.mat``),
    ``horizontal_dirs_nonorthogonal`` (2, 3), its two horizontal directions (signs as stored)."""

    name: str
    image_path: Path
    width: int
    height: int
    K: np.ndarray
    zenith_dir: np.ndarray
    horizontal_dirs: np.ndarray
    horizontal_dirs_nonorthogonal: np.ndarray | None = None

    @property
    def focal_px(self) -> float:
        return float(self.K[0, 0])

    @property
    def _pixel_to_normalized(self) -> np.ndarray:
        return camera.normalization_matrix(self.width, self.height)

    def point_from_direction(self, direction: np.ndarray) -> np.ndarray:
        """(..., 3) camera directions -> (..., 3) unit homogeneous VPs in normalized coordinates."""
        return camera.unit(np.asarray(direction) @ (self._pixel_to_normalized @ self.K).T)

    def direction_from_point(self, point: np.ndarray) -> np.ndarray:
        """(..., 3) homogeneous normalized points -> (..., 3) unit camera directions (sign arbitrary)."""
        back = np.linalg.inv(self._pixel_to_normalized @ self.K)
        return camera.unit(np.asarray(point) @ back.T)

    @property
    def zenith_vp(self) -> np.ndarray:
        return self.point_from_direction(self.zenith_dir)

    @property
    def horizontal_vps(self) -> np.ndarray:
        return self.point_from_direction(self.horizontal_dirs)

    @property
    def horizon(self) -> np.ndarray:
        """The image of the plane orthogonal to the zenith, built from zenith plus intrinsics."""
        k_n = self._pixel_to_normalized @ self.K
        return camera.horizon_from_zenith_vp(self.zenith_vp, k_n)

    @property
    def horizon_nonorthogonal(self) -> np.ndarray | None:
        """The second ground-truth horizon, (b) in the README: the line through the two horizontal
        VPs of the non-orthogonal fit (normalized homogeneous), or None without that fit."""
        if self.horizontal_dirs_nonorthogonal is None:
            return None
        v = self.point_from_direction(self.horizontal_dirs_nonorthogonal)
        return camera.unit(np.cross(v[0], v[1]))

    @property
    def up(self) -> np.ndarray:
        return camera.orient_up(self.zenith_dir)

    @property
    def vfov(self) -> float:
        return float(camera.vfov_from_focal_px(self.focal_px, self.height))


def read_york_urban_csv(gt_csv: str | Path, image_dir: str | Path | None = None,
                        nonorthogonal_csv: str | Path | None = None) -> list[YorkUrbanRecord]:
    """Read ``gt.csv`` of the York Urban subset (columns documented in its README).

    Images are looked up as ``<image_dir>/<name>.jpg`` (default: ``images/`` beside the CSV).
    ``nonorthogonal_csv`` (default: ``gt_nonorthogonal.csv`` beside it, when it exists; same
    columns) gives each image's ``horizontal_dirs_nonorthogonal``.
    """
    gt_csv = Path(gt_csv)
    image_dir = Path(image_dir) if image_dir is not None else gt_csv.parent / "images"
    if nonorthogonal_csv is None and (gt_csv.parent / "gt_nonorthogonal.csv").exists():
        nonorthogonal_csv = gt_csv.parent / "gt_nonorthogonal.csv"
    vec = lambda row, key: np.array([float(row[f"{key}_{a}"]) for a in "xyz"]) * _YUD_TO_CAMERA  # noqa: E731
    nonorth = {}
    if nonorthogonal_csv is not None:
        with open(nonorthogonal_csv, newline="") as fh:
            nonorth = {row["name"]: camera.unit(np.stack([vec(row, "hvp1"), vec(row, "hvp2")])) for row in csv.DictReader(fh)}
    records = []
    with open(gt_csv, newline="") as fh:
        for row in csv.DictReader(fh):
            f, cx, cy = float(row["focal_px"]), float(row["cx"]), float(row["cy"])
            records.append(
                YorkUrbanRecord(
                    name=row["name"],
                    image_path=image_dir / f"{row['name']}.jpg",
                    width=int(row["width"]),
                    height=int(row["height"]),
                    K=camera.intrinsics_px(f, int(row["width"]), int(row["height"]), cx, cy),
                    zenith_dir=camera.unit(vec(row, "zenith")),
                    horizontal_dirs=camera.unit(np.stack([vec(row, "hvp1"), vec(row, "hvp2")])),
                    horizontal_dirs_nonorthogonal=nonorth.get(row["name"]),
                )
            )
    return records


@dataclass(frozen=True)
class OfficialListRow:
    """One row of an official CTRL-C GSV/SUN360 list (no header): image and line-file paths, FoV
    (deg), pitch (deg), roll (deg), focal (px) and two pseudo horizontal VPs (2, 2) in pixels."""

    image: str
    line_file: str
    vfov_deg: float
    pitch_deg: float
    roll_deg: float
    focal_px: float
    pseudo_vps_px: np.ndarray

    def camera(self, width: int, height: int) -> camera.CameraGeometry:
        return camera.CameraGeometry.from_focal_px(width, height, np.radians(self.pitch_deg), np.radians(self.roll_deg), self.focal_px)


def _csv_rows(path: str | Path, min_columns: int):
    """(line number, row) of the non-empty rows of a header-less CSV, each with at least
    ``min_columns`` columns (else :class:`DatasetFormatError` naming the line)."""
    with open(path, newline="") as fh:
        for n, row in enumerate(csv.reader(fh), start=1):
            if not row:
                continue
            if len(row) < min_columns:
                raise DatasetFormatError(f"{path}:{n}: expected {min_columns} columns, got {len(row)}")
            yield n, row


def _floats(path, n: int, values) -> list[float]:
    try:
        return [float(x) for x in values]
    except ValueError as err:
        raise DatasetFormatError(f"{path}:{n}: {err}") from err


def read_official_list(path: str | Path) -> list[OfficialListRow]:
    """Read an official CTRL-C list such as ``gsv_test_20210313.csv``."""
    rows = []
    for n, row in _csv_rows(path, 10):
        v = _floats(path, n, row[2:10])
        rows.append(OfficialListRow(row[0], row[1], v[0], v[1], v[2], v[3], np.array(v[4:8]).reshape(2, 2)))
    return rows



@dataclass
class ImageRecord:
    """One image and its ground truth (None where the format has none).

    zenith_vp (3,), horizon (3,) and horizontal_vps (k, 3) are unit homogeneous in normalized
    coordinates of the ORIGINAL image; vfov in radians; focal_px in pixels; pitch and roll in
    radians. ``line_file`` is an official-format segment CSV (x0, y0, x1, y1 per row, pixels).
    ``horizon_nonorthogonal`` (3,): a second ground-truth horizon where a dataset has two
    definitions (York Urban: the line through the non-orthogonal fit's horizontal VPs, while
    ``horizon`` is the image of the plane orthogonal to the zenith).

    Some formats give pixel ground truth without the image size, which normalization needs.
    ``pixel_gt`` holds it until ``with_size`` converts it: ``horizon_line_px`` (3,) a homogeneous
    line in 0-based pixels, ``horizon_centred_px`` (2, 2) two horizon points relative to the image
    centre with y down, ``horizontal_vps_px`` (k, 2) pixel points.

    For evaluation: ``up`` (3,) the true up vector, ``K_n`` (3, 3) the true intrinsics in
    normalized coordinates when the principal point is not the image centre (York Urban), and
    ``image`` the pixels when the record is made in memory (synthetic scenes, crops).
    """

    image_path: Path | None = None
    name: str = ""
    width: int | None = None
    height: int | None = None
    pitch: float | None = None
    roll: float | None = None
    vfov: float | None = None
    focal_px: float | None = None
    zenith_vp: np.ndarray | None = None
    horizon: np.ndarray | None = None
    horizontal_vps: np.ndarray | None = None
    line_file: Path | None = None
    pixel_gt: dict = field(default_factory=dict, repr=False)
    up: np.ndarray | None = None
    K_n: np.ndarray | None = None
    image: np.ndarray | None = field(default=None, repr=False)
    meta: dict = field(default_factory=dict, repr=False)
    horizon_nonorthogonal: np.ndarray | None = None
    _derived: dict = field(default_factory=dict, repr=False, compare=False)  # name -> the value with_size computed

    def _is_derived(self, name: str) -> bool:
        """Whether ``name`` still holds the value :meth:`with_size` computed (not one set since)."""
        return name in self._derived and getattr(self, name) is self._derived[name]

    def load_image(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB: ``image`` if set, else read from ``image_path`` at full size
        (``imageio.read_rgb``; raises ``imageio.ImageError``)."""
        if self.image is not None:
            return self.image
        if self.image_path is None:
            raise ValueError(f"record {self.name} has neither image nor image_path")
        return read_rgb(self.image_path)

    @property
    def intrinsics_n(self) -> np.ndarray | None:
        """The true normalized intrinsics: ``K_n``, else ``diag(f, f, 1)`` from the FoV, else None."""
        if self.K_n is not None:
            return self.K_n
        if self.vfov is None or self.width is None:
            return None
        return camera.intrinsics_normalized(float(camera.focal_normalized_from_vfov(self.vfov, self.width, self.height)))

    @property
    def has(self) -> frozenset:
        """Which ground truth exists: a subset of {"pitch_roll", "fov", "zenith", "horizon", "horizontal_vps"}."""
        out = set()
        if self.pitch is not None and self.roll is not None:
            out.add("pitch_roll")
        if self.vfov is not None or self.focal_px is not None:
            out.add("fov")
        if self.zenith_vp is not None or "pitch_roll" in out:
            out.add("zenith")
        if self.horizon is not None or "pitch_roll" in out or {"horizon_line_px", "horizon_centred_px"} & self.pixel_gt.keys():
            out.add("horizon")
        if (self.horizontal_vps is not None and len(self.horizontal_vps)) or "horizontal_vps_px" in self.pixel_gt:
            out.add("horizontal_vps")
        return frozenset(out)

    def with_size(self, width: int, height: int) -> "ImageRecord":
        """Set the image size and every target that depends on it. Returns self.

        Targets this method derived (the FoV from ``focal_px``; the zenith VP and horizon from
        pitch, roll and FoV; what ``pixel_gt`` converts to) are derived again for a new size, so
        none is left from an earlier (e.g. assumed) size. A size-dependent target given directly
        (normalized ``zenith_vp``, ``horizon``, ``horizontal_vps``, ``K_n``) belongs to the size the
        record already had: changing that size raises ValueError instead of keeping it stale."""
        width, height = int(width), int(height)
        self._derived = dict(self._derived)  # copies (dataclasses.replace) must not share it
        if self.width is not None and (self.width, self.height) != (width, height):
            given = [n for n in _SIZE_DEPENDENT if getattr(self, n) is not None and not self._is_derived(n)]
            if given:
                raise DatasetFormatError(f"{self.name or self.image_path}: {', '.join(given)} given for "
                                         f"{self.width}x{self.height}; cannot move to {width}x{height}")
            for n in list(self._derived):
                if self._is_derived(n):
                    setattr(self, n, None)
            self._derived = {}
        self.width, self.height = width, height

        def derive(name: str, value) -> None:
            setattr(self, name, value)
            self._derived[name] = value  # the very object: a value set later by hand is not "derived"

        if self.focal_px is not None and (self.vfov is None or self._is_derived("vfov")):
            derive("vfov", float(camera.vfov_from_focal_px(self.focal_px, height)))
        if self.pitch is not None and self.roll is not None and self.vfov is not None and self.zenith_vp is None:
            cam = camera.CameraGeometry(self.width, self.height, self.pitch, self.roll, self.vfov)
            derive("zenith_vp", cam.zenith_vp)
            if self.horizon is None:
                derive("horizon", cam.horizon)
        if self.up is None and self.pitch is not None and self.roll is not None:
            self.up = camera.up_from_pitch_roll(self.pitch, self.roll)  # the same at every size
        elif (self.up is None or self._is_derived("up")) and self.zenith_vp is not None and self.vfov is not None:
            derive("up", camera.up_from_zenith_vp(self.zenith_vp, camera.focal_normalized_from_vfov(self.vfov, width, height)))
        gt = self.pixel_gt
        if self.horizon is None and "horizon_line_px" in gt:
            derive("horizon", camera.homogeneous_lines_px_to_normalized(gt["horizon_line_px"], width, height))
        if self.horizon is None and "horizon_centred_px" in gt:
            pts = np.asarray(gt["horizon_centred_px"], float) + np.array([width / 2.0, height / 2.0])
            derive("horizon", camera.horizon_from_border_points_px(pts, width, height))
        if self.horizontal_vps is None and "horizontal_vps_px" in gt:
            pts = camera.pixels_to_normalized(np.asarray(gt["horizontal_vps_px"], float).reshape(-1, 2), width, height)
            derive("horizontal_vps", camera.unit(np.concatenate([pts, np.ones((len(pts), 1))], axis=1)))
        return self


_SIZE_DEPENDENT = ("zenith_vp", "horizon", "horizontal_vps", "K_n", "horizon_nonorthogonal")  # normalized: tied to a size


def load_official_list(list_csv: str | Path, root: str | Path | None = None, image_size: tuple[int, int] | None = None) -> list[ImageRecord]:
    """An official GSV/SUN360 list (or a builder folder's CSV) -> records.

    Paths in the CSV are relative to ``root`` (default: the CSV's folder). The official lists do
    not store the image size: it is read from each image's header (``imageio.image_size``, no
    decoding), or from ``image_size`` (W, H) when the caller knows it; where neither is known
    (a missing file) it is filled in when the image is read (``with_size``). Pitch and roll are
    degrees in the file, radians here; the pseudo VPs are pixels of the listed image.
    """
    root = Path(root) if root is not None else Path(list_csv).parent
    out = []
    for row in read_official_list(list_csv):
        rec = ImageRecord(
            root / row.image, row.image, pitch=float(np.radians(row.pitch_deg)), roll=float(np.radians(row.roll_deg)),
            focal_px=row.focal_px, line_file=(root / row.line_file) if row.line_file.strip() else None, pixel_gt={"horizontal_vps_px": row.pseudo_vps_px},
        )
        size = image_size if image_size is not None else image_size_of(rec.image_path)
        out.append(rec.with_size(*size) if size is not None else rec)
    return out


def read_line_file(path: str | Path, min_length_px: float = 10.0) -> np.ndarray:
    """Official segment CSV (x0, y0, x1, y1 per row, pixels) -> (N, 4) float64, longer than min_length_px."""
    try:
        segs = np.loadtxt(path, delimiter=",", ndmin=2, dtype=np.float64)
    except (OSError, ValueError) as err:
        raise DatasetFormatError(f"{path}: {err}") from err
    if segs.size == 0:
        return np.zeros((0, 4))
    if segs.shape[1] < 4:
        raise DatasetFormatError(f"{path}: expected 4 columns, got {segs.shape[1]}")
    segs = segs[:, :4]
    return segs[np.linalg.norm(segs[:, 2:] - segs[:, :2], axis=1) > min_length_px]


def write_line_file(path: str | Path, segments_px: np.ndarray) -> None:
    """(N, 4) pixel segments -> official segment CSV."""
    np.savetxt(path, np.asarray(segments_px).reshape(-1, 4), delimiter=",", fmt="%.4f")


def load_york_urban(path: str | Path) -> list[ImageRecord]:
    """York Urban: our ``gt.csv`` (see ``read_york_urban_csv``) or the database root of the
    original layout (``<root>/<name>/<name>.jpg``, ``<name>GroundTruthVP_Orthogonal_CamParams.mat``
    and ``<root>/cameraParameters.mat``). The principal point is not the image centre; zenith VP,
    horizon and horizontal VPs are exact for it. Pitch and roll are relative to the optical axis."""
    path = Path(path)
    return records_from_york_urban(read_york_urban_csv(path) if path.suffix == ".csv" else read_york_urban_mat(path))


def records_from_york_urban(yud_records) -> list[ImageRecord]:
    """``YorkUrbanRecord`` -> ``ImageRecord`` with the true K (principal point included) as
    ``K_n``, the true up vector and the exact zenith VP, horizon and horizontal VPs, and the
    second horizon definition (``horizon_nonorthogonal``) where the non-orthogonal fit exists."""
    out = []
    for r in yud_records:
        pitch, roll = camera.pitch_roll_from_up(r.up)
        out.append(ImageRecord(
            image_path=r.image_path, name=r.name, width=r.width, height=r.height, pitch=float(pitch), roll=float(roll),
            vfov=r.vfov, focal_px=r.focal_px, zenith_vp=r.zenith_vp, horizon=r.horizon, horizontal_vps=r.horizontal_vps,
            up=r.up, K_n=camera.normalization_matrix(r.width, r.height) @ r.K, horizon_nonorthogonal=r.horizon_nonorthogonal))
    return out


def read_york_urban_mat(root: str | Path) -> list[YorkUrbanRecord]:
    """The original York Urban layout; directions in the database's y-up frame are converted."""
    from scipy.io import loadmat

    root = Path(root)
    cam_file = root / "cameraParameters.mat"
    if not cam_file.exists():
        raise DatasetFormatError(f"{cam_file}: missing (York Urban camera parameters)")
    cam = loadmat(str(cam_file))
    focal_px = float(np.squeeze(cam["focal"])) / float(np.squeeze(cam["pixelSize"]))
    pp = np.squeeze(cam["pp"]).astype(float) - 1.0  # MATLAB 1-based -> 0-based
    records = []
    for mat in sorted(root.glob("*/*GroundTruthVP_Orthogonal_CamParams.mat")):
        name = mat.parent.name
        image_path = mat.parent / f"{name}.jpg"
        vps = np.asarray(loadmat(str(mat))["vp_orthogonal"], dtype=float)  # (3, 3) columns are directions
        dirs = camera.unit(vps.T * _YUD_TO_CAMERA)
        zi = int(np.argmax(np.abs(dirs[:, 1])))  # the zenith is the most vertical direction
        horiz = np.delete(dirs, zi, axis=0)
        fit = mat.parent / f"{name}GroundTruthVP_CamParams.mat"  # the non-orthogonal fit, same column order
        horiz_b = None
        if fit.exists():
            horiz_b = np.delete(camera.unit(np.asarray(loadmat(str(fit))["vp"], dtype=float).T * _YUD_TO_CAMERA), zi, axis=0)
        records.append(YorkUrbanRecord(name, image_path, 640, 480, camera.intrinsics_px(focal_px, 640, 480, pp[0], pp[1]), dirs[zi], horiz,
                                       horiz_b))
    if not records:
        raise DatasetFormatError(f"{root}: no */*GroundTruthVP_Orthogonal_CamParams.mat found")
    return records


def load_ecd(folder: str | Path) -> list[ImageRecord]:
    """Eurasian Cities: ``<n>.jpg`` with ``<n>hor.mat`` holding ``horizon``, a homogeneous line
    that we read as 1-based MATLAB pixel coordinates (the official loader passes it on as is).
    Horizon only. Images without a ``hor.mat`` are left out."""
    from scipy.io import loadmat

    out = []
    for image_path in sorted(Path(folder).glob("*.jpg")):
        mat = image_path.with_name(image_path.stem + "hor.mat")
        if not mat.exists():
            continue
        try:
            a, b, c = np.asarray(loadmat(str(mat))["horizon"], dtype=float).reshape(-1)[:3]
        except Exception as err:  # scipy raises several types for broken files
            raise DatasetFormatError(f"{mat}: {err}") from err
        out.append(ImageRecord(image_path, image_path.name, pixel_gt={"horizon_line_px": np.array([a, b, c + a + b])}))
    return out


def load_hlw(list_csv: str | Path, image_root: str | Path | None = None) -> list[ImageRecord]:
    """HLW: rows ``image, x_left, y_left, x_right, y_right``: two horizon points in pixels relative
    to the image centre with y pointing UP (HLW's convention; the official loader negates y too).
    Horizon only. Images are under ``image_root`` (default: the CSV's folder)."""
    list_csv = Path(list_csv)
    image_root = Path(image_root) if image_root is not None else list_csv.parent
    out = []
    for n, row in _csv_rows(list_csv, 5):
        x1, y1, x2, y2 = _floats(list_csv, n, row[1:5])
        out.append(ImageRecord(image_root / row[0], row[0], pixel_gt={"horizon_centred_px": np.array([[x1, -y1], [x2, -y2]])}))
    return out


def load_image_folder(folder_or_glob: str | Path) -> list[ImageRecord]:
    """A folder (recursively) or a glob of images, without ground truth."""
    p = Path(folder_or_glob)
    if p.is_dir():
        paths = sorted(q for q in p.rglob("*") if is_image_path(q))
    else:
        paths = sorted(Path(q) for q in glob.glob(str(folder_or_glob), recursive=True) if is_image_path(q))
    return [ImageRecord(q, q.name) for q in paths]


# ---------------------------------------------------------------------------------------------
# Which format, and records ready to score
# ---------------------------------------------------------------------------------------------

DATA_FORMATS = ("auto", "yud", "official", "hlw", "ecd")


def detect_format(path: str | Path) -> str:
    """The format of a ground-truth file or folder: ``yud`` (York Urban ``gt.csv`` or ``.mat``
    root), ``ecd`` (folder with ``*hor.mat``), ``official`` (GSV/SUN360 list: 10 columns) or
    ``hlw`` (5 columns). Raises :class:`DatasetFormatError` when it cannot tell."""
    path = Path(path)
    if path.is_dir():
        if (path / "cameraParameters.mat").exists():
            return "yud"
        if any(path.glob("*hor.mat")):
            return "ecd"
        raise DatasetFormatError(f"{path}: a folder that is neither York Urban (.mat layout) nor ECD")
    try:
        with open(path, newline="") as fh:
            first = fh.readline()
    except (OSError, UnicodeDecodeError) as err:
        raise DatasetFormatError(f"{path}: cannot read ({err})") from err
    if first.startswith("name,index,width"):
        return "yud"
    n = len(first.rstrip("\n").split(","))
    if n >= 10:
        return "official"
    if n == 5:
        return "hlw"
    raise DatasetFormatError(f"{path}: cannot tell the format from its first line (York Urban gt.csv starts "
                             f"'name,index,width', an official list has 10 or more columns, an HLW csv 5)")


def load_records(path: str | Path, fmt: str = "auto", root: str | Path | None = None) -> tuple[str, list[ImageRecord]]:
    """Any ground-truth file or folder -> (format, records). York Urban records are complete;
    official lists read each image's size from its header; records of the other formats learn
    their image size (and the ground truth that needs it) when the image is read
    (:meth:`ImageRecord.with_size`, which derives every size-dependent target again). ``root``: folder the paths of an
    official list or an HLW csv are relative to. Raises :class:`DatasetFormatError`."""
    path = Path(path)
    if not path.exists():
        raise DatasetFormatError(f"{path}: not found")
    if fmt not in DATA_FORMATS:
        raise DatasetFormatError(f"format must be one of {DATA_FORMATS}, got {fmt!r}")
    fmt = detect_format(path) if fmt == "auto" else fmt
    if fmt == "yud":
        return fmt, load_york_urban(path)
    if fmt == "official":
        return fmt, load_official_list(path, root=root, image_size=None)
    if fmt == "hlw":
        return fmt, load_hlw(path, image_root=root)
    return fmt, load_ecd(path)
