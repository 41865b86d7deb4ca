"""GNM/NWM trajectory folders: `<traj>/<i>.jpg` + `traj_data.pkl` {position (T, 2), yaw (T,)}.

The folders carry no timestamps, so the frame rate is a per-dataset setting (go_stanford 4 Hz,
Go2 about 10 Hz): a faster source gets steady timestamps at 1 / rate and is resampled to the
project's 0.25 s step by taking the latest frame and pose at each tick, as bags are.

`traj_data.pkl` is the only pickle the project ever reads, and it is read by an unpickler
that can rebuild numpy arrays and nothing else: a pickle is a program, and a downloaded
dataset must not be able to run code.
"""

from __future__ import annotations

import io
import math
import pickle
from pathlib import Path

import numpy as np

from nwm_core.data.image_codecs import decode_jpeg, encode_jpeg
from nwm_core.data.trajectory import STEP_SECONDS, Trajectory, latest_at_ticks
from nwm_core.errors import DataError

POSES_FILE = "traj_data.pkl"
GNM_RATE_HZ = 1 / STEP_SECONDS  # the published GNM/NWM folders are already at the project's 4 Hz

# Exactly what numpy (1.x: numpy.core, 2.x: numpy._core) needs to rebuild plain and object arrays.
_ALLOWED_GLOBALS = {
    (module, name)
    for module in ("numpy.core.multiarray", "numpy._core.multiarray")
    for name in ("_reconstruct", "scalar")
} | {("numpy", "ndarray"), ("numpy", "dtype")}


class _NumpyOnlyUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) not in _ALLOWED_GLOBALS:
            raise pickle.UnpicklingError(f"refusing to load {module}.{name}: only numpy arrays are allowed")
        return super().find_class(module, name)


MAX_POSES_FILE_BYTES = 64 << 20  # real files are kilobytes; a bigger one is not a trajectory


def load_numpy_pickle(path: Path) -> object:
    """Unpickle a file that may contain only numpy arrays, dicts, lists and plain scalars.

    The bytes are read first (size-capped) and unpickled from memory, so a damaged length
    field cannot make the unpickler allocate gigabytes; any malformation is a DataError.
    """
    try:
        size = Path(path).stat().st_size
        if size > MAX_POSES_FILE_BYTES:
            raise DataError(f"{path}: {size} bytes is too large for a {POSES_FILE} (limit {MAX_POSES_FILE_BYTES})")
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise DataError(f"{path}: file not found") from None
    try:
        return _NumpyOnlyUnpickler(io.BytesIO(data)).load()
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError,
            MemoryError, OverflowError, RecursionError) as error:
        raise DataError(f"{path}: not a numpy-only pickle: {error or type(error).__name__}") from None


def _as_float_column(values: object, field: str, path: Path) -> np.ndarray:
    """(T,) float64 from a plain or object array whose elements may be 1-element arrays."""
    try:
        return np.array([float(np.ravel(v)[0]) for v in np.asarray(values, dtype=object).ravel()])
    except (TypeError, ValueError, IndexError) as error:
        raise DataError(f"{path}: field '{field}' is not a sequence of numbers: {error}") from None


def read_gnm_poses(path: Path) -> np.ndarray:
    """(T, 3) poses from a `traj_data.pkl`, handling go_stanford's object arrays."""
    data = load_numpy_pickle(path)
    if not isinstance(data, dict) or not {"position", "yaw"} <= data.keys():
        raise DataError(f"{path}: expected a dict with 'position' and 'yaw'")
    position = np.asarray(data["position"], dtype=object)
    if position.ndim != 2 or position.shape[1] < 2:
        raise DataError(f"{path}: 'position' must have shape (T, 2), got {position.shape}")
    x = _as_float_column(position[:, 0], "position", path)
    y = _as_float_column(position[:, 1], "position", path)
    yaw = _as_float_column(data["yaw"], "yaw", path)
    if len(yaw) != len(x):
        raise DataError(f"{path}: {len(yaw)} yaw values for {len(x)} positions")
    return np.stack([x, y, yaw], axis=1)


def check_rate_hz(rate_hz: float) -> float:
    """`rate_hz` as a float, or a DataError unless it is finite and at least 4 Hz.

    Resampling only drops frames: a slower source would repeat frames, teaching standing still between jumps.
    """
    try:
        rate = float(rate_hz)
    except (TypeError, ValueError):
        raise DataError(f"frame rate {rate_hz!r}: not a number of Hz") from None
    if not math.isfinite(rate) or rate < GNM_RATE_HZ:
        raise DataError(f"frame rate {rate_hz!r} Hz: must be finite and at least {GNM_RATE_HZ:g} Hz (the 0.25 s step)")
    return rate


def rate_suffix(rate_hz: float) -> str:
    """The `@HZ` of a data source spec recorded at `rate_hz` ('' at the default 4 Hz), exact when parsed back."""
    if rate_hz == GNM_RATE_HZ:
        return ""
    return f"@{int(rate_hz)}" if float(rate_hz).is_integer() else f"@{rate_hz!r}"


def resample_steps(count: int, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """(timestamps (N,) s, source indices (N,)): the frame kept at each 0.25 s tick.

    The source has `count` frames at a steady `rate_hz`; at 4 Hz every frame is kept, stamped 0, 0.25, ...
    """
    rate = check_rate_hz(rate_hz)
    if count == 0:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    stamps_ns = np.round(np.arange(count) * (1e9 / rate)).astype(np.int64)  # (count,)
    ticks_ns, (index,) = latest_at_ticks([stamps_ns])
    return ticks_ns / 1e9, index


def read_gnm_trajectory(folder: Path, frames: bool = True, rate_hz: float = GNM_RATE_HZ,
                        fov_degrees: float | None = None) -> Trajectory:
    """One GNM trajectory folder recorded at `rate_hz`, at 4 Hz; only the kept frames are decoded.

    `frames=False` reads poses only (e.g. `scand_odom`). `fov_degrees`: the dataset's camera, its horizontal field
    of view across the frames' width (the folders do not store it; `data.splits` keeps the known ones).
    """
    folder = Path(folder)
    poses = read_gnm_poses(folder / POSES_FILE)
    timestamps, keep = resample_steps(len(poses), rate_hz)
    images = None
    if frames:
        decoded = []
        for step, index in enumerate(keep):
            image_path = folder / f"{index}.jpg"
            try:
                data = image_path.read_bytes()
            except FileNotFoundError:
                raise DataError(f"{image_path}: frame of step {step} is missing ({len(poses)} poses)") from None
            decoded.append(decode_jpeg(data, f"{image_path} (step {step})"))
        shapes = {image.shape for image in decoded}
        if len(shapes) > 1:
            raise DataError(f"{folder}: frames have differing sizes {sorted(shapes)}")
        images = np.stack(decoded) if decoded else None
    return Trajectory(str(folder), poses[keep], timestamps, images, fov_degrees)


def read_gnm_dataset(root: Path, frames: bool = True, rate_hz: float = GNM_RATE_HZ,
                     fov_degrees: float | None = None) -> list[Trajectory]:
    """Every trajectory folder (one holding `traj_data.pkl`) directly under `root`, sorted by name, at 4 Hz."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: dataset folder not found")
    folders = sorted(p.parent for p in root.glob(f"*/{POSES_FILE}"))
    if not folders:
        raise DataError(f"{root}: no '<trajectory>/{POSES_FILE}' found")
    return [read_gnm_trajectory(folder, frames, rate_hz, fov_degrees) for folder in folders]


def write_gnm_trajectory(trajectory: Trajectory, folder: Path) -> Path:
    """Write a trajectory as a GNM folder: plain float64 arrays, frames as `<i>.jpg`."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if trajectory.frames is not None:
        for step, frame in enumerate(trajectory.frames):
            (folder / f"{step}.jpg").write_bytes(encode_jpeg(frame))
    poses = {"position": trajectory.poses[:, :2].copy(), "yaw": trajectory.poses[:, 2].copy()}
    with open(folder / POSES_FILE, "wb") as file:
        pickle.dump(poses, file)
    return folder
