"""One asset's health: its metrics' samples since its last maintenance, their baseline (the
first healthy samples) and their trend against the asset's limits, with the remaining useful
life (RUL) the trend predicts."""

from __future__ import annotations

import statistics
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .trend import crossing, theil_sen


@dataclass(frozen=True)
class Metric:
    """A measured figure of an asset: its unit, the limit where the asset is worn (None:
    watched and trended, no limit known yet: never advised), and which way is worse (+1: a
    rise, -1: a fall)."""

    name: str
    unit: str
    limit: float | None
    worse: int = 1


@dataclass(frozen=True)
class HealthSettings:
    """baseline: samples after a maintenance that make the baseline; window: the recent
    samples a trend is fitted over; trust: the samples a trend needs before it predicts;
    horizon: an advisory when a limit is predicted within this many samples (picks for the
    cup); repeat: an active advisory's RUL is said again after this many samples;
    hold_after_s: the held vacuum is judged from this long after the seal (s), over the
    hold's last hold_window_s (s: the seal's transient, tau 0.15 s, is 0.7 kPa of the mean
    of a whole 2 s hold, 0.01 of its last half second); link_window_s: the link's error
    rate is sampled over windows this long (s of the twin's time)."""

    baseline: int = 20
    window: int = 200
    trust: int = 50
    horizon: int = 300
    repeat: int = 50
    hold_after_s: float = 0.2
    hold_window_s: float = 0.5
    link_window_s: float = 600.0

    def __post_init__(self) -> None:
        if not (2 <= self.baseline and 3 <= self.trust <= self.window and self.horizon > 0
                and self.repeat > 0 and 0.0 <= self.hold_after_s < 10.0
                and 0.05 <= self.hold_window_s < 10.0
                and 1.0 <= self.link_window_s <= 86_400.0):
            raise ValueError(f"health settings out of range: {self}")


@dataclass(frozen=True)
class MetricHealth:
    """A metric now: the median of its last samples, its baseline, its limit, its trend's
    slope (unit per sample) and where the trend meets the limit: `rul` samples from now
    (None: it does not head there, or too few samples yet; 0: past it)."""

    name: str
    unit: str
    value: float | None
    baseline: float | None
    limit: float | None
    slope: float | None
    rul: float | None


@dataclass(frozen=True)
class AssetHealth:
    """An asset now: `count` samples (picks, moves) since its maintenance at `since` (wall s,
    None: none recorded), by whom; its counters; its metrics; its RUL (the soonest metric's,
    samples, and hours at the recent rate); `advise`: why it is due, "" while it is not."""

    name: str
    unit: str
    count: int
    since: float | None
    by: str
    counters: dict[str, float]
    metrics: tuple[MetricHealth, ...]
    rul: float | None
    rul_hours: float | None
    advise: str


@dataclass(frozen=True)
class MetricTrend:
    """A metric's recent samples (`n`: each one's number since the maintenance, `value`)
    and its trend: the Theil-Sen line `slope` n + `intercept` (None: too few samples)."""

    name: str
    unit: str
    limit: float | None
    n: tuple[int, ...]
    value: tuple[float, ...]
    slope: float | None
    intercept: float | None


#: samples whose median is a metric's value now
RECENT = 5


def _figure(value: float | None) -> str:
    """A figure as an advisory says it: four digits, never in powers of ten."""
    return "-" if value is None else f"{value:.4g}" if abs(value) < 1e4 else f"{value:.0f}"


@dataclass
class Asset:
    """The samples of one asset since its maintenance (not thread-safe: the monitor's lock)."""

    name: str
    unit: str
    metrics: tuple[Metric, ...]
    settings: HealthSettings
    count: int = 0
    since: float | None = None
    by: str = ""
    counters: dict[str, float] = field(default_factory=dict)
    first: dict[str, list[float]] = field(default_factory=dict)
    recent: dict[str, deque[tuple[int, float]]] = field(default_factory=dict)
    times: deque[float] = field(default_factory=deque)  # the recent samples' times (s)
    _fits: dict[str, tuple[tuple[int, tuple[int, float]], tuple[float, float]]] = field(
        default_factory=dict)  # metric -> (its samples' (count, last), its line)

    def __post_init__(self) -> None:
        self.maintained(self.since, self.by, dict(self.counters))

    def maintained(self, since: float | None, by: str, counters: dict[str, float]) -> None:
        """Start afresh (a maintenance done at `since`, wall s): no samples, the counters
        given."""
        self.count, self.since, self.by, self.counters = 0, since, by, counters
        self.first = {m.name: [] for m in self.metrics}
        self.recent = {m.name: deque(maxlen=self.settings.window) for m in self.metrics}
        self.times = deque(maxlen=self.settings.window)
        self._fits = {}

    def add(self, values: dict[str, float | None], t: float) -> None:
        """One sample (a metric None: not measured this time), taken at `t` (wall s)."""
        self.count += 1
        self.times.append(t)
        for metric in self.metrics:
            value = values.get(metric.name)
            if value is None:
                continue
            first = self.first[metric.name]
            if len(first) < self.settings.baseline:
                first.append(value)
            self.recent[metric.name].append((self.count, value))

    def first_from(self, data: dict[str, Any]) -> None:
        """A recorded sample into the baseline (loading the record)."""
        for metric in self.metrics:
            first = self.first[metric.name]
            if data.get(metric.name) is not None and len(first) < self.settings.baseline:
                first.append(float(data[metric.name]))

    def recent_from(self, n: int, data: dict[str, Any], t: float) -> None:
        """A recorded sample, the `n`th, taken at `t`, into the recent ones (loading)."""
        self.times.append(t)
        for metric in self.metrics:
            if data.get(metric.name) is not None:
                self.recent[metric.name].append((n, float(data[metric.name])))

    def health(self) -> AssetHealth:
        """The asset now; `advise` says the first metric past its limit or predicted to reach
        it within the horizon."""
        s = self.settings
        metrics, advise = [], ""
        for metric in self.metrics:
            first, recent = self.first[metric.name], self.recent[metric.name]
            value = statistics.median(v for _, v in list(recent)[-RECENT:]) if recent else None
            baseline = statistics.median(first) if len(first) >= s.baseline else None
            slope = rul = None
            limit = metric.limit
            past = value is not None and limit is not None and (value - limit) * metric.worse >= 0
            if past:
                rul = 0.0
            elif len(recent) >= s.trust:
                slope, intercept = self._fit(metric.name)
                at = None if limit is None else crossing(slope, intercept, limit, metric.worse)
                rul = None if at is None else max(at - self.count, 0.0)
            metrics.append(MetricHealth(metric.name, metric.unit, value, baseline,
                                        metric.limit, slope, rul))
            if not advise and rul is not None and rul <= s.horizon:
                now, bound = f"{metric.name} {_figure(value)} {metric.unit}", _figure(limit)
                advise = (f"{now} is past its limit {bound}" if past else
                          f"{now}: its trend is at its limit {bound}" if rul < 0.5 else
                          f"{now} heads for its limit {bound} within ~{rul:.0f} {self.unit}")
        ruls = [m.rul for m in metrics if m.rul is not None]
        rul = min(ruls) if ruls else None
        return AssetHealth(self.name, self.unit, self.count, self.since, self.by,
                           dict(self.counters), tuple(metrics), rul, self._hours(rul), advise)

    def trends(self) -> tuple[MetricTrend, ...]:
        """Each metric's recent samples and its fitted line (what the health panel plots)."""
        out = []
        for metric in self.metrics:
            recent = list(self.recent[metric.name])
            line = self._fit(metric.name) if len(recent) >= self.settings.trust \
                else (None, None)
            out.append(MetricTrend(metric.name, metric.unit, metric.limit,
                                   tuple(n for n, _ in recent), tuple(v for _, v in recent),
                                   *line))
        return tuple(out)

    def _fit(self, name: str) -> tuple[float, float]:
        """The Theil-Sen line through a metric's recent samples, fitted once per new sample
        (health is read twice a second by the gateways, under the monitor's lock that the
        snapshots' thread takes too)."""
        recent = self.recent[name]
        key = (len(recent), recent[-1])
        cached = self._fits.get(name)
        if cached is None or cached[0] != key:
            cached = (key, theil_sen(*np.array(recent, dtype=float).T))
            self._fits[name] = cached
        return cached[1]

    def _hours(self, samples: float | None) -> float | None:
        """`samples` as hours at the recent rate (the median time between samples)."""
        if samples is None or len(self.times) < 2:
            return None
        gaps = np.diff(np.array(self.times))
        return samples * float(np.median(gaps)) / 3600.0
