"""Recordings and datasets, whatever their format: the one place that tells GNM, RECON and bags apart.

`source_format` / `read_trajectory` read one recording (CLI tools, bag conversion); a `DataSource`
names one dataset for training and evaluation as a `KIND[?][@HZ][,fov=DEG]:WHERE[:SELECT]` spec:

    synth:COUNT[@FIRST_SEED[@STEPS]]   trajectories rendered on the fly by the project's renderer
    gnm[@HZ][,fov=DEG]:FOLDER[:traj,traj]  GNM/NWM folders (also `nwm data synth --format gnm` output)
    recon:FILE_OR_FOLDER               RECON HDF5 file(s)
    bag:BAG_OR_FOLDER                  rosbag2 / ROS 1 bag(s)

A `?` after the kind (`gnm?:...`) marks a source optional: if its files are missing it is
skipped with a message instead of failing, so a recipe that names the workspace's real data
still runs on a plain clone. GNM folders have no timestamps, so `@HZ` gives the rate they were
recorded at (default 4; `gnm?@10:../shared/data/go2` for the ~10 Hz Go2) and they are resampled
to 4 Hz; recon files are 4 Hz, bags carry timestamps and synth renders at 4 Hz, so only gnm takes
a rate. `,fov=DEG` gives a GNM dataset's camera, its horizontal field of view across the frames' width
(the folders do not store it; `data.splits` keeps the known ones, `nwm data camera-fov` measures them);
synthetic trajectories carry their renderer's own. Each source is one dataset for per-dataset weighting and
metrics.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from nwm_core.data.camera import check_fov_degrees
from nwm_core.data.gnm import GNM_RATE_HZ, POSES_FILE, check_rate_hz, rate_suffix, read_gnm_dataset, read_gnm_trajectory
from nwm_core.data.recon import read_recon_trajectory
from nwm_core.data.rosbag import read_bag_trajectory
from nwm_core.data.samples import EncodedTrajectory, encode_trajectory
from nwm_core.data.synth.generate import synthetic_trajectory
from nwm_core.data.trajectory import Trajectory
from nwm_core.errors import DataError
from nwm_core.representation.base import Representation

KINDS = ("synth", "gnm", "recon", "bag")
RECON_SUFFIXES = (".h5", ".hdf5")
BAG_SUFFIXES = (".bag", ".mcap", ".db3")


def source_format(path: Path) -> str:
    """'gnm', 'recon' or 'bag', from what is on disk."""
    path = Path(path)
    if path.is_dir() and (path / POSES_FILE).is_file():
        return "gnm"
    if path.suffix in RECON_SUFFIXES and path.is_file():
        return "recon"
    if (path.is_file() and path.suffix in BAG_SUFFIXES) or (path.is_dir() and (path / "metadata.yaml").is_file()):
        return "bag"
    if not path.exists():
        raise DataError(f"{path}: not found")
    raise DataError(f"{path}: not a GNM folder ({POSES_FILE}), RECON file ({'/'.join(RECON_SUFFIXES)}), "
                    "ROS 1 .bag or rosbag2 folder (metadata.yaml)")


def read_trajectory(path: Path, image_topic: str | None = None, odometry_topic: str | None = None,
                    camera_info_topic: str | None = None) -> Trajectory:
    """A 4 Hz trajectory with frames from a GNM folder, a RECON HDF5 file or a ROS 1 / rosbag2 bag (with its
    camera's field of view when the bag has a CameraInfo)."""
    kind = source_format(Path(path))
    if kind == "gnm":
        return read_gnm_trajectory(Path(path))
    if kind == "recon":
        return read_recon_trajectory(Path(path))
    return read_bag_trajectory(Path(path), image_topic, odometry_topic, camera_info_topic)


@dataclass(frozen=True)
class DataSource:
    kind: str
    where: str
    select: tuple[str, ...] = ()
    optional: bool = False
    rate_hz: float = GNM_RATE_HZ  # the frame rate the source was recorded at (gnm only)
    fov_degrees: float | None = None  # the camera's horizontal field of view across the frames (gnm only)

    @classmethod
    def parse(cls, spec: str) -> DataSource:
        head, _, rest = spec.partition(":")
        head, *options = head.split(",")
        fov = None
        for option in options:
            key, _, value = option.partition("=")
            if key != "fov" or not value:
                raise DataError(f"data source {spec!r}: unknown option {option!r}; the one option is fov=DEGREES")
            try:
                fov = check_fov_degrees(value, "fov")
            except DataError as error:
                raise DataError(f"data source {spec!r}: {error}") from None
        head, has_rate, rate = head.partition("@")
        optional = head.endswith("?")
        kind = head.removesuffix("?")
        if kind not in KINDS or not rest:
            raise DataError(f"data source {spec!r}: expected KIND[?][@HZ]:WHERE[:SELECT] "
                            f"with KIND in {', '.join(KINDS)}")
        if has_rate and kind != "gnm":
            raise DataError(f"data source {spec!r}: only gnm takes a frame rate (@HZ); {kind} is read at its own rate")
        if fov is not None and kind != "gnm":
            raise DataError(f"data source {spec!r}: only gnm takes a camera (fov=); {kind} knows its own or has none")
        try:
            rate_hz = check_rate_hz(rate) if has_rate else GNM_RATE_HZ
        except DataError as error:
            raise DataError(f"data source {spec!r}: {error}") from None
        where, _, select = rest.partition(":")
        return cls(kind, where, tuple(s for s in select.split(",") if s), optional, rate_hz, fov)

    @property
    def name(self) -> str:
        return "synthetic" if self.kind == "synth" else Path(self.where).name

    def spec(self) -> str:
        select = ":" + ",".join(self.select) if self.select else ""
        camera = "" if self.fov_degrees is None else f",fov={self.fov_degrees!r}"
        return f"{self.kind}{'?' if self.optional else ''}{rate_suffix(self.rate_hz)}{camera}:{self.where}{select}"

    def trajectories(self) -> list[Trajectory]:
        if self.kind == "synth":
            return self._synthetic()
        path = Path(self.where)
        if not path.exists():
            raise DataError(f"data source {self.spec()}: {path} not found")
        if self.kind == "gnm":
            camera = dict(rate_hz=self.rate_hz, fov_degrees=self.fov_degrees)
            if self.select:
                return [read_gnm_trajectory(path / name, **camera) for name in self.select]
            if (path / POSES_FILE).is_file():
                return [read_gnm_trajectory(path, **camera)]
            return read_gnm_dataset(path, **camera)
        if self.kind == "recon":
            files = sorted(path.glob("*.h5")) + sorted(path.glob("*.hdf5")) if path.is_dir() else [path]
            return [read_recon_trajectory(file) for file in files]
        bags = [path] if path.suffix in BAG_SUFFIXES or (path / "metadata.yaml").is_file() else sorted(
            p for p in path.iterdir() if p.suffix == ".bag" or (p / "metadata.yaml").is_file())
        return [read_bag_trajectory(bag) for bag in bags]

    def _synthetic(self) -> list[Trajectory]:
        try:
            count, first_seed, steps = ([int(x) for x in self.where.split("@")] + [0, 100])[:3]
        except ValueError:
            raise DataError(f"data source {self.spec()}: synth takes COUNT[@FIRST_SEED[@STEPS]]") from None
        if count < 1 or steps < 2:
            raise DataError(f"data source {self.spec()}: need COUNT >= 1 and STEPS >= 2")
        return [synthetic_trajectory(first_seed + i, steps) for i in range(count)]


def load_trajectories(sources: list[DataSource]) -> dict[str, list[Trajectory]]:
    """{dataset name: trajectories}; optional sources whose files are missing are skipped with a message."""
    datasets: dict[str, list[Trajectory]] = {}
    for source in sources:
        try:
            trajectories = source.trajectories()
        except DataError as error:
            if not source.optional:
                raise
            print(f"skipping optional data source {source.spec()}: {error}", file=sys.stderr)
            continue
        datasets.setdefault(source.name, []).extend(trajectories)
    if not datasets:
        raise DataError("no data: every data source was skipped")
    return datasets


def load_encoded(sources: list[DataSource], representation: Representation) -> dict[str, list[EncodedTrajectory]]:
    """{dataset name: its trajectories, every frame encoded once}."""
    return {name: [encode_trajectory(t, representation) for t in trajectories]
            for name, trajectories in load_trajectories(sources).items()}
