"""Link faults of the simulator: loss, latency, jitter, blackouts, UGV pauses, position noise.

A fault plan applies per link: every UAV's MAVLink link (both directions) and every UGV's
Zenoh publication and MAVLink rover link. Times are simulated seconds (the config's clock).

Command-line SPEC (``safeland sim --faults SPEC``), comma-separated ``[scope.]key=value``:

- ``loss=P``          drop each packet with probability P (0..1)
- ``latency=S``       add S seconds of one-way delay
- ``jitter=S``        add a further uniform random delay in [0, S] s
- ``blackout=A-B``    no traffic at all between simulated times A and B (repeatable)
- ``noise=S``         Gaussian noise of standard deviation S metres on reported positions
- ``ugv_pause=ID:A-B`` UGV ID stops publishing its Zenoh state between A and B (stale
  state; the liveliness token stays), repeatable; also written ``ugvID.pause=A-B``
- ``seed=N``          seed of the fault random generator (default 0: runs are repeatable)

``scope`` is ``uav`` or ``ugv`` (all links of that kind) or ``uavN`` / ``ugvN`` (one
vehicle by id); without a scope an item applies to every link. Example:
``loss=0.05,latency=0.05,jitter=0.02,blackout=10-12,ugv_pause=2:5-8,uav2.noise=0.02``.
"""
from __future__ import annotations

import heapq
import math
import re
from dataclasses import dataclass, field, replace
from typing import Any, Generic, Iterable, TypeVar

import numpy as np

Window = tuple[float, float]
T = TypeVar("T")

_WINDOW = re.compile(r"^\s*(-?\d+(?:\.\d*)?)\s*-\s*(-?\d+(?:\.\d*)?)\s*$")
_SCOPE = re.compile(r"^(uav|ugv)(\d*)$")
#: most packets one link may hold in its delay line before the oldest are dropped
MAX_DELAYED = 4096


class FaultSpecError(ValueError):
    """A --faults SPEC (or faults mapping) that cannot be used; the message names the item."""


@dataclass(frozen=True)
class LinkFaults:
    """Faults of one link. Times in simulated seconds, noise in metres."""

    loss: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    blackouts: tuple[Window, ...] = ()
    noise_m: float = 0.0
    pauses: tuple[Window, ...] = ()

    @property
    def delays(self) -> bool:
        """True when packets on this link are held back (latency or jitter)."""
        return self.latency_s > 0.0 or self.jitter_s > 0.0

    @property
    def active(self) -> bool:
        """True when this link drops, delays or blacks out anything."""
        return self.loss > 0.0 or self.delays or bool(self.blackouts)

    def in_blackout(self, t: float) -> bool:
        """True during a blackout window at simulated time ``t``."""
        return any(a <= t < b for a, b in self.blackouts)

    def paused(self, t: float) -> bool:
        """True while a UGV's Zenoh publication is paused at simulated time ``t``."""
        return any(a <= t < b for a, b in self.pauses)


@dataclass(frozen=True)
class FaultPlan:
    """Link faults for every vehicle: one default plus overrides by kind and by id."""

    default: LinkFaults = LinkFaults()
    by_kind: dict[str, dict[str, Any]] = field(default_factory=dict)
    by_link: dict[str, dict[str, Any]] = field(default_factory=dict)
    seed: int = 0

    def for_link(self, kind: str, vehicle_id: int) -> LinkFaults:
        """The faults of ``kind`` ('uav' or 'ugv') vehicle ``vehicle_id``."""
        faults = self.default
        for overrides in (self.by_kind.get(kind, {}), self.by_link.get(f"{kind}{vehicle_id}", {})):
            faults = _apply(faults, overrides)
        return faults

    def rng(self, kind: str, vehicle_id: int) -> np.random.Generator:
        """An independent, repeatable random generator for one link."""
        return np.random.default_rng([self.seed, 0 if kind == "uav" else 1, vehicle_id])

    @classmethod
    def from_spec(cls, spec: str | None) -> "FaultPlan":
        """Parse a command-line SPEC (see the module docstring); raise :class:`FaultSpecError`."""
        return cls._build(_spec_items(spec))

    @classmethod
    def from_mapping(cls, data: dict[str, Any], spec: str | None = None) -> "FaultPlan":
        """Build a plan from a mapping shaped like the proposed ``sim.faults`` config section,
        then apply a command-line ``spec`` on top (its values win, its windows add up).

        ``{"loss": 0.05, "blackouts": [[10, 12]], "links": {"uav2": {"noise_m": 0.02}},
        "ugv_pauses": {2: [[5, 8]]}, "seed": 0}`` (link keys as in :class:`LinkFaults`).
        """
        return cls._build(_mapping_items(data) + _spec_items(spec))

    @classmethod
    def _build(cls, items: Iterable[tuple[str, str, str]]) -> "FaultPlan":
        default: dict[str, Any] = {}
        by_kind: dict[str, dict[str, Any]] = {}
        by_link: dict[str, dict[str, Any]] = {}
        seed = 0
        for scope, name, value in items:
            label = f"{scope + '.' if scope else ''}{name}={value}"
            if name == "seed" and not scope:
                seed = _int(value, label)
                continue
            if name == "ugv_pause" and not scope:
                ugv_id, colon, window = value.partition(":")
                if not colon:
                    raise FaultSpecError(f"fault item {label!r}: expected ugv_pause=ID:A-B")
                scope, name, value = f"ugv{_int(ugv_id, label)}", "pause", window
            target = _target(scope, label, default, by_kind, by_link)
            key, parsed = _parse_item(name, value, label)
            if key in ("blackouts", "pauses"):
                target[key] = tuple(target.get(key, ())) + (parsed,)
            else:
                target[key] = parsed
        return cls(default=_apply(LinkFaults(), default), by_kind=by_kind, by_link=by_link, seed=seed)


def _spec_items(spec: str | None) -> list[tuple[str, str, str]]:
    items = []
    for raw in (spec or "").split(","):
        raw = raw.strip()
        if not raw:
            continue
        key, sep, value = raw.partition("=")
        if not sep:
            raise FaultSpecError(f"fault item {raw!r}: expected key=value")
        scope, _, name = key.strip().rpartition(".")
        items.append((scope, name, value.strip()))
    return items


def _mapping_items(data: dict[str, Any]) -> list[tuple[str, str, str]]:
    items: list[tuple[str, str, str]] = []

    def add(scope: str, section: dict[str, Any]) -> None:
        for key, value in section.items():
            if key in ("blackouts", "pauses"):
                items.extend((scope, key[:-1], f"{a}-{b}") for a, b in value)
            elif key not in ("links", "ugv_pauses", "seed"):
                items.append((scope, key, str(value)))

    add("", data)
    for scope, section in (data.get("links") or {}).items():
        add(scope, section)
    for ugv_id, windows in (data.get("ugv_pauses") or {}).items():
        items.extend((f"ugv{ugv_id}", "pause", f"{a}-{b}") for a, b in windows)
    if "seed" in data:
        items.append(("", "seed", str(data["seed"])))
    return items


def _target(scope: str, label: str, default: dict, by_kind: dict, by_link: dict) -> dict[str, Any]:
    if not scope:
        return default
    match = _SCOPE.match(scope)
    if not match:
        raise FaultSpecError(f"fault item {label!r}: scope must be uav, ugv, uavN or ugvN")
    kind, number = match.groups()
    return by_link.setdefault(scope, {}) if number else by_kind.setdefault(kind, {})


def _parse_item(name: str, value: str, label: str) -> tuple[str, Any]:
    if name == "loss":
        p = _float(value, label)
        if not 0.0 <= p <= 1.0:
            raise FaultSpecError(f"fault item {label!r}: loss must be within 0..1")
        return "loss", p
    if name in ("latency", "latency_s", "jitter", "jitter_s", "noise", "noise_m"):
        x = _float(value, label)
        if x < 0.0:
            raise FaultSpecError(f"fault item {label!r}: must be >= 0")
        key = {"latency": "latency_s", "jitter": "jitter_s", "noise": "noise_m"}.get(name, name)
        return key, x
    if name in ("blackout", "pause"):
        match = _WINDOW.match(value)
        if not match or float(match.group(1)) >= float(match.group(2)):
            raise FaultSpecError(f"fault item {label!r}: expected a window A-B with A < B (simulated s)")
        return name + "s", (float(match.group(1)), float(match.group(2)))
    raise FaultSpecError(f"fault item {label!r}: unknown fault {name!r} "
                         "(loss, latency, jitter, blackout, noise, ugv_pause, pause, seed)")


def _apply(faults: LinkFaults, overrides: dict[str, Any]) -> LinkFaults:
    if not overrides:
        return faults
    merged = dict(overrides)
    for key in ("blackouts", "pauses"):
        if key in merged:
            merged[key] = tuple(getattr(faults, key)) + tuple(merged[key])
    return replace(faults, **merged)


def _float(value: str, label: str) -> float:
    try:
        x = float(value)
    except ValueError:
        raise FaultSpecError(f"fault item {label!r}: {value!r} is not a number") from None
    if not math.isfinite(x):
        raise FaultSpecError(f"fault item {label!r}: must be finite")
    return x


def _int(value: str, label: str) -> int:
    try:
        return int(value)
    except ValueError:
        raise FaultSpecError(f"fault item {label!r}: {value!r} is not an integer") from None


class FaultyLink(Generic[T]):
    """Applies one direction of a link's faults to packets: drop, or hold until due.

    ``offer(t, item)`` returns True when ``item`` may go now; a held item comes back from
    ``due(t)`` once its delivery time has passed. Counters: ``dropped``, ``delayed``.
    """

    def __init__(self, faults: LinkFaults, rng: np.random.Generator):
        self.faults = faults
        self._rng = rng
        self._heap: list[tuple[float, int, T]] = []
        self._seq = 0
        self.dropped = 0
        self.delayed = 0

    def offer(self, t: float, item: T) -> bool:
        """Admit ``item`` at simulated time ``t``: True to pass it on at once."""
        f = self.faults
        if f.blackouts and f.in_blackout(t):
            self.dropped += 1
            return False
        if f.loss > 0.0 and self._rng.random() < f.loss:
            self.dropped += 1
            return False
        if not f.delays:
            return True
        release = t + f.latency_s + (self._rng.random() * f.jitter_s if f.jitter_s > 0.0 else 0.0)
        if len(self._heap) >= MAX_DELAYED:
            heapq.heappop(self._heap)
            self.dropped += 1
        self._seq += 1
        heapq.heappush(self._heap, (release, self._seq, item))
        self.delayed += 1
        return False

    def due(self, t: float) -> list[T]:
        """Items whose delivery time is at or before simulated time ``t``, oldest first."""
        out: list[T] = []
        heap = self._heap
        while heap and heap[0][0] <= t:
            out.append(heapq.heappop(heap)[2])
        return out
