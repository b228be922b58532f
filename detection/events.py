"""Contact events from the momentum observer's residual: each contact's start and end.

The generalised-momentum observer (:class:`detection.MomentumObserver`, docs/physics.md section 5)
gives the external joint torque through a first-order lag. :class:`ContactEvents` turns its
residual stream into contacts with two thresholds (hysteresis) and a minimum gap:

* a contact **starts** at the first sample at which any watched joint's ``|r_j|`` exceeds its
  start threshold (``start_nm``, per joint; the observer's default 2 Nm);
* it **ends** once every ``|r_j|`` has stayed at or below ``end_fraction`` of that threshold for
  ``min_gap_s``; its end time is the last sample above that lower threshold. A residual that
  rises above the start threshold again within the gap continues the same contact (the ringing of
  a hit, a bounce), so one physical contact is one event.

The object is a small streaming state machine fed one residual sample (or one step's block of
samples) at a time; it imports no simulator and allocates nothing per sample.

Example:
    >>> ev = ContactEvents(ContactEventSettings(start_nm=2.0), dof=1)
    >>> [ev.update(t / 1000, [r]) for t, r in enumerate([0.0, 3.0, 0.5, 0.0])]
    ['idle', 'started', 'active', 'active']
    >>> ev.contact.start_s
    0.001
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from envs.validate import check_number

__all__ = ["ACTIVE", "ENDED", "IDLE", "STARTED", "Contact", "ContactEventSettings", "ContactEvents"]

IDLE, STARTED, ACTIVE, ENDED = "idle", "started", "active", "ended"  # what ContactEvents.update says


@dataclass(frozen=True, kw_only=True)
class ContactEventSettings:
    """Hysteresis thresholds and gap of :class:`ContactEvents`.

    Attributes:
        start_nm: a contact starts when any watched joint's ``|r|`` exceeds this, Nm (one number, or
            one per joint as a tuple). 2 Nm is :class:`detection.MomentumObserver`'s default: a
            collision-free protocol run stays below 0.5 Nm, a 0.25 m/s hand tap crosses 2 Nm 3 ms
            after its onset (README, "Detection and reaction").
        end_fraction: a contact may end once every ``|r_j|`` is at or below this fraction of its
            start threshold, in (0, 1].
        min_gap_s: how long the residual must stay below the end threshold before the contact ends;
            a new crossing within it continues the contact, s (>= 0).
    """

    start_nm: float | tuple[float, ...] = 2.0
    end_fraction: float = 0.5
    min_gap_s: float = 0.05

    def __post_init__(self) -> None:
        raw = self.start_nm
        v = np.asarray(raw, dtype=np.float64) if not isinstance(raw, bool | str) else np.asarray(np.nan)
        if v.ndim > 1 or v.size == 0 or not np.all(np.isfinite(v) & (v > 0.0)):
            raise ValueError(
                f"start_nm must be a positive number of Nm or a tuple of them (one per joint), got {raw!r}"
            )
        object.__setattr__(self, "start_nm", float(v) if v.ndim == 0 else tuple(float(x) for x in v))
        check_number("end_fraction", self.end_fraction, lo=0.0, hi=1.0, lo_open=True)
        check_number("min_gap_s", self.min_gap_s, lo=0.0, hi=10.0, unit="s")

    def thresholds(self, dof: int) -> NDArray[np.float64]:
        """The start threshold of each of ``dof`` joints, Nm.

        Raises:
            ValueError: a per-joint ``start_nm`` with another number of joints.
        """
        t = np.asarray(self.start_nm, dtype=np.float64)
        if t.ndim == 1 and t.size != dof:
            raise ValueError(f"start_nm has {t.size} values; the residual has {dof} joints")
        return np.broadcast_to(t, (dof,)).copy()


@dataclass(frozen=True, kw_only=True)
class Contact:
    """One contact as the residual shows it.

    Attributes:
        index: its number in the episode (0 first).
        start_s: time of the first sample above the start threshold, s.
        end_s: time of its last sample above the end threshold, s (None while it lasts).
        peak_nm: the largest ``|r_j|`` over the watched joints so far, Nm.
    """

    index: int
    start_s: float
    end_s: float | None = None
    peak_nm: float = 0.0


class ContactEvents:
    """Contacts from a residual stream (see the module docstring).

    Args:
        settings: thresholds and gap (default: :class:`ContactEventSettings`).
        dof: joints in each residual sample.
        joints: the joints watched (indices, base 0); None: all.

    After every :meth:`update`, :attr:`contact` is the current contact (None when there is none;
    after "ended", the contact that just ended, with its ``end_s``, until the next update),
    :attr:`level` the latest ``max_j |r_j| / start_j`` and :attr:`count` the contacts begun since
    the reset.
    """

    def __init__(
        self, settings: ContactEventSettings | None = None, *, dof: int = 7, joints: tuple[int, ...] | None = None
    ) -> None:
        self.settings = settings or ContactEventSettings()
        if not isinstance(self.settings, ContactEventSettings):
            raise ValueError(f"settings must be a ContactEventSettings, got {settings!r}")
        if isinstance(dof, bool) or not isinstance(dof, int) or dof < 1:
            raise ValueError(f"dof must be a positive number of joints, got {dof!r}")
        watched = tuple(range(dof)) if joints is None else tuple(joints)
        if not watched or not all(isinstance(j, int) and 0 <= j < dof for j in watched):
            raise ValueError(f"joints must be None or joint indices in [0, {dof}), got {joints!r}")
        self.dof = dof
        self.joints = watched
        self._watched = np.asarray(watched)
        self._start = self.settings.thresholds(dof)[self._watched]
        self._end = self._start * self.settings.end_fraction
        self.reset()

    def reset(self) -> None:
        """Forget the episode: no contact, none counted."""
        self.contact: Contact | None = None
        self.level = 0.0
        self.count = 0
        self._last_above_s = -np.inf  # the last sample above the end threshold in the current contact
        self._last_t = -np.inf
        self._ended = False

    @property
    def active(self) -> bool:
        """Whether a contact lasts (started and not ended)."""
        return self.contact is not None and self.contact.end_s is None

    def update(self, time_s: float | ArrayLike, residual: ArrayLike) -> str:
        """Take one sample (``residual`` (dof,) at ``time_s``) or a block ((K, dof) at times (K,)).

        Returns:
            "started" if a contact began in this update, else "ended" if one ended, else "active"
            while one lasts, else "idle". (A block in which one contact ends and the next begins
            says "started".)

        Raises:
            ValueError: a residual of the wrong shape or not finite, or times that do not increase.
        """
        r = np.asarray(residual, dtype=np.float64)
        t = np.atleast_1d(np.asarray(time_s, dtype=np.float64))
        if r.ndim == 1:
            r = r[None, :]
        if r.ndim != 2 or r.shape[1] != self.dof or t.shape != (r.shape[0],):
            raise ValueError(
                f"residual must be ({self.dof},) or (K, {self.dof}) with K times, got {r.shape} and {t.shape}"
            )
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(t))):
            raise ValueError(f"residual and time_s must be finite, got {r.tolist()} at {t.tolist()}")
        if t[0] <= self._last_t or np.any(np.diff(t) <= 0.0):
            raise ValueError(f"time_s must increase, got {t.tolist()} after {self._last_t}")
        mag = np.abs(r[:, self._watched])
        above_start = np.any(mag > self._start, axis=1)
        above_end = np.any(mag > self._end, axis=1)
        peaks = mag.max(axis=1)
        self.level = float(np.max(mag / self._start, axis=1)[-1])
        if self._ended:  # the contact that ended is reported once
            self.contact, self._ended = None, False
        said = IDLE
        gap = self.settings.min_gap_s
        # Few samples per update (one per control step): the state machine walks them.
        for i in range(t.size):
            ti = float(t[i])
            c = self.contact
            if c is None or c.end_s is not None:
                if above_start[i]:
                    self.contact = Contact(index=self.count, start_s=ti, peak_nm=float(peaks[i]))
                    self.count += 1
                    self._last_above_s = ti
                    self._ended = False
                    said = STARTED
                continue
            if above_end[i]:
                self._last_above_s = ti
            if peaks[i] > c.peak_nm:
                self.contact = c = Contact(index=c.index, start_s=c.start_s, peak_nm=float(peaks[i]))
            if ti - self._last_above_s >= gap - 1e-12 and not above_end[i]:
                self.contact = Contact(index=c.index, start_s=c.start_s, end_s=self._last_above_s, peak_nm=c.peak_nm)
                self._ended = True
                if said != STARTED:
                    said = ENDED
            elif said == IDLE:
                said = ACTIVE
        self._last_t = float(t[-1])
        return said
