"""What nwm_node reports on /diagnostics: the health of its inputs and its requests' latency.

In the spirit of diagnostic_updater's frequency and timestamp checks: the windows below keep the
recent arrivals and latencies, `health` turns them into a level and a message, and `status` into
the node's one DiagnosticStatus with every counter as a key-value.
"""

from __future__ import annotations

import threading
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue


class LatencyWindow:
    """The last few hundred latencies, for percentiles in diagnostics."""

    def __init__(self, size: int = 256):
        self._values: deque[float] = deque(maxlen=size)
        self._lock = threading.Lock()

    def add(self, value_ms: float) -> None:
        with self._lock:
            self._values.append(value_ms)

    def percentiles(self) -> tuple[float, float]:
        with self._lock:
            if not self._values:
                return float("nan"), float("nan")
            p50, p95 = np.percentile(np.asarray(self._values), [50, 95])
        return float(p50), float(p95)


class ArrivalWindow:
    """Arrival times of one input, for a windowed rate and the age of the newest arrival."""

    def __init__(self, size: int = 4096):
        self._times: deque[float] = deque(maxlen=size)
        self._lock = threading.Lock()

    def add(self, now: float) -> None:
        with self._lock:
            self._times.append(now)

    def rate_hz(self, now: float, window_s: float, since: float) -> float:
        """Arrivals per second over the last `window_s` (or since `since`, if later)."""
        start = max(now - window_s, since)
        with self._lock:
            count = sum(1 for t in self._times if start <= t <= now)
        return count / max(now - start, 1e-3)

    def age_s(self, now: float) -> float | None:
        with self._lock:
            return now - self._times[-1] if self._times else None

    def clear(self) -> None:
        with self._lock:
            self._times.clear()


def health(node, now: float) -> tuple[int, str]:
    """Level and message, in the spirit of diagnostic_updater's frequency and timestamp checks."""
    if node.state_label != "active":
        return DiagnosticStatus.OK, f"{node.state_label}: not taking frames"
    if not (node.predictor and node.predictor.history_length):
        return DiagnosticStatus.WARN, "waiting for camera frames"
    kept_age = node.arrivals["kept"].age_s(now)
    image_age = node.arrivals["image"].age_s(now)
    if kept_age is None:  # the history outlived a reset of the arrival windows: judge by time since activation
        kept_age = now - node.active_since
    for level, limit in ((DiagnosticStatus.ERROR, node.param("stale_error_s")),
                         (DiagnosticStatus.WARN, node.param("stale_warn_s"))):
        if kept_age > limit:
            if image_age is None or image_age > limit:
                return level, f"camera silent for {kept_age:.1f} s: the history is stale"
            return level, f"no frame entered the history for {kept_age:.1f} s: camera frames are rejected"
    odometry_age = node.arrivals["odometry"].age_s(now)
    if odometry_age is not None and odometry_age > node.param("stale_warn_s"):
        return DiagnosticStatus.WARN, f"odometry silent for {odometry_age:.1f} s: new frames get no pose"
    window = node.param("rate_window_s")
    kept_rate = node.arrivals["kept"].rate_hz(now, window, node.active_since)
    if now - node.active_since >= window and kept_rate < 0.5 * node.param("sample_rate_hz"):
        return DiagnosticStatus.WARN, (f"frames enter the history at {kept_rate:.2f} Hz, "
                                       f"below sample_rate_hz={node.param('sample_rate_hz')}")
    return node.scan_intake.health(now) or node.camera_intake.health() or (DiagnosticStatus.OK, "serving")

def status(node, now: float) -> DiagnosticStatus:
    """The node's one DiagnosticStatus: its health, counters, input rates and ages, latency and start-up state."""
    window = node.param("rate_window_s")
    p50, p95 = node.latency.percentiles()

    def age(name: str) -> str:
        value = node.arrivals[name].age_s(now)
        return "nan" if value is None else f"{value:.2f}"

    values = {**node.counters,
              "image_rate_hz": f"{node.arrivals['image'].rate_hz(now, window, node.active_since):.2f}",
              "kept_rate_hz": f"{node.arrivals['kept'].rate_hz(now, window, node.active_since):.2f}",
              "odometry_rate_hz": f"{node.arrivals['odometry'].rate_hz(now, window, node.active_since):.2f}",
              "rate_window_s": window,
              "image_age_s": age("image"), "kept_age_s": age("kept"), "odometry_age_s": age("odometry"),
              "history_length": node.predictor.history_length if node.predictor else 0,
              "cache_bytes": node.predictor.cache_nbytes() if node.predictor else 0,
              "last_history_reset": node.last_history_reset,
              "latency_p50_ms": f"{p50:.1f}", "latency_p95_ms": f"{p95:.1f}", "state": node.state_label,
              **node.scan_intake.values(now),
              **node.camera_intake.values(now, node.predictor.fov_degrees if node.predictor else float("nan")),
              **serving_values(node.predictor, node.warmup_s)}
    level, message = health(node, now)
    # named as diagnostic_updater names a status with use_fqn: two robots' nodes stay apart
    return DiagnosticStatus(level=level, name=f"{node.get_fully_qualified_name()}: world model",
                            hardware_id=node.param("hardware_id"), message=message,
                            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])


def serving_values(predictor, warmup_s: float) -> dict[str, str]:
    """How the model serves: its warm-up seconds, and each compiled candidate count's state ("off" when the node
    compiles nothing; a failed count's reason in compile_errors)."""
    background = predictor.background_compile if predictor else None
    values = {"warmup_s": f"{warmup_s:.2f}", "compile": background.describe() if background else "off"}
    if background and background.errors:
        values["compile_errors"] = "; ".join(f"{count}: {error}" for count, error in background.errors.items())
    return values
