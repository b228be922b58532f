"""Contact events from the momentum observer's residual: each contact's start and end.

The generalised-momentum observer (:class:`detection.MomentumObserver`, docs/physics.md section 5)
gives the external joint torque through a first-order lag. :class:`ContactEvents` turns its
residual stream into contacts with two thresholds (hysteresis), a minimum gap and a mean over the
arm's ringing period:

* a contact **starts** at the first sample at which any watched joint's ``|r_j|`` exceeds its
  start threshold (``start_nm``, per joint; the observer's default 2 Nm);
* it **ends** once every joint's residual, averaged over the last ``ring_period_s`` (since the
  contact's start, if that is shorter), has stayed at or below ``end_fraction`` of that threshold
  for ``min_gap_s``; its end time is the last sample at which that mean was above the lower
  threshold. A mean that rises above it again within the gap continues the same contact (a
  bounce), so one physical contact is one event;
* after an end, while the raw residual still rings (some ``|r_j|`` above the end threshold within
  the last ``ring_period_s``), a new contact starts only when a joint's *mean* passes its start
  threshold, or its ``|r_j|`` rises more than the start threshold above the largest ``|r_j|`` of
  the last period (a free ringing decays; a swing beyond the last one is new energy: a new hit);
  once the ringing has died, the raw residual starts contacts again.

Why the mean (measured on the earlier grid, with the first version's joint readings, and kept): a hit
rings the arm's elastic-joint modes (docs/physics.md section 3; damping ratio 0.05), which those
readings (torque sensors ``tau + K Phi (eta - eta_static)``, rigid encoders) showed the observer's rigid
model as an external torque; the link side's readings of the current default balance it with the
link's motion (docs/physics.md section 7.6), so little of it reaches the residual now, and the mean
costs nothing there (on the regenerated grid every material's deployed precision is the same with the
raw rule; the 0.2 s gap below is what lifts "no collision", 0.895 -> 0.939). After the release that
ringing was a free, decaying oscillation about zero: on the training grid's validation experiments it
was strongest on joints 2 and 4 at
11.3-13.3 Hz (5-95 %; median 12.3 Hz, an 81 ms period), 1-4 Nm just after the release and decaying
with a time constant of about 0.3 s (``1 / (zeta omega)`` = 0.26 s at 12.3 Hz), so the raw
residual stays above the 0.5 Nm end level for up to 0.45 s after the contact has ended. A contact
force, by contrast, only pushes: the torque it gives has the sign of ``J^T n`` on every joint, so
its mean over a ringing period stays away from zero while it lasts. A mean over one period
removes the ringing (a moving average has a zero at ``1 / ring_period_s``) and keeps the contact.
``ring_period_s = 0`` tests the raw residual (the rule before it: the ringing holds the contact).

Why a 0.2 s gap: the struck body surrogates (hand, lower and upper arm) bounce on the tool. On the
validation experiments a hit on one gives a median of 5 bursts of contact force, separated by up to
0.23 s (median 45-63 ms, 90 % within 0.19 s); the gap makes them one contact, one object. With the
raw residual the ringing bridged them (and the contact's end came up to 0.45 s late).

The object is a small streaming state machine fed one residual sample (or one step's block of
samples) at a time; it imports no simulator, and one compiled call per update (:func:`walk`) checks
the samples and advances the state, which lives in preallocated arrays.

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
from numba import njit
from numpy.typing import ArrayLike, NDArray

from envs.validate import check_number

__all__ = ["ACTIVE", "ENDED", "IDLE", "STARTED", "Contact", "ContactEventSettings", "ContactEvents", "walk"]

IDLE, STARTED, ACTIVE, ENDED = "idle", "started", "active", "ended"  # what ContactEvents.update says
_SAID = (IDLE, STARTED, ACTIVE, ENDED)  # by :func:`walk`'s return code

# :func:`walk`'s state array, by slot: the phase (no contact, one lasts, one just ended), contacts
# begun, the current contact's index, start, end (NaN while it lasts) and peak, the last sample whose
# tested value (the mean) was above the end threshold, the last sample's time, the latest level, a
# counter bumped whenever the contact (what :attr:`ContactEvents.contact` shows) changes, whether a
# ring-down follows an ended contact, the last sample whose raw residual was above the end threshold,
# and the running mean's window: the newest sample's row in the buffer and the samples it holds.
(
    _PHASE,
    _COUNT,
    _INDEX,
    _START_S,
    _END_S,
    _PEAK_NM,
    _LAST_ABOVE_S,
    _LAST_T,
    _LEVEL,
    _VERSION,
    _RINGING,
    _LAST_LOUD_S,
    _HEAD,
    _N_WINDOW,
) = range(14)
_STATE_SIZE = 14
# the fastest residual stream the mean's window is sized for (the IMU's 10 kHz; control steps are >= 1 ms)
_MIN_STEP_S = 1e-4
_NONE, _LASTS, _JUST_ENDED = 0.0, 1.0, 2.0  # phases
_NOT_FINITE, _NOT_INCREASING = -1, -2  # walk's error codes (nothing changed)


@dataclass(frozen=True, kw_only=True)
class ContactEventSettings:
    """Hysteresis thresholds and gap of :class:`ContactEvents`.

    Attributes:
        start_nm: a contact starts when any watched joint's ``|r|`` exceeds this, Nm (one number, or
            one per joint as a tuple). 2 Nm is :class:`detection.MomentumObserver`'s default: a
            collision-free protocol run stays below 0.5 Nm, a 0.25 m/s hand tap crosses 2 Nm 3 ms
            after its onset (README, "Detection and reaction").
        end_fraction: a contact may end once every joint's residual, averaged over
            ``ring_period_s`` (the raw ``|r_j|`` with 0), is at or below this fraction of its start
            threshold, in (0, 1].
        min_gap_s: how long the (mean) residual must stay below the end threshold before the contact
            ends; a new crossing within it continues the contact, s (>= 0). Default 0.2 s: the struck
            body surrogates' bursts of contact lie up to 0.23 s apart (module docstring).
        ring_period_s: the period of the arm's ringing that the end test averages over, s (0 to 1;
            0: the raw residual, as before this setting). Default 0.08 s: the lowest elastic-joint
            mode the Panda's hits ring, 12.3 Hz median (11.3-13.3 Hz, 5-95 %) in the residual after
            the release on the earlier training grid's validation experiments (the first version's joint
            readings; module docstring). On that
            split's labelled windows (docs/contact_detection.md) 0.08 s put no report on a window
            without contact; 0.06 and 0.1 s (notches at 16.7 and 10 Hz) let the ringing through
            (upper arm precision 0.908 and 0.971).
    """

    start_nm: float | tuple[float, ...] = 2.0
    end_fraction: float = 0.5
    min_gap_s: float = 0.2
    ring_period_s: float = 0.08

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
        check_number("ring_period_s", self.ring_period_s, lo=0.0, hi=1.0, unit="s")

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
        end_s: time of its last sample whose tested residual (the mean over ``ring_period_s``, or
            the raw one with 0) was above the end threshold, s (None while it lasts).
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
        # walk's constants: per joint the start and end thresholds (Nm) and whether it is watched
        self._consts = np.zeros((3, dof))
        self._consts[0, self._watched] = self._start
        self._consts[1, self._watched] = self._end
        self._consts[2, self._watched] = 1.0
        self._gap_s = float(self.settings.min_gap_s)
        self._ring_s = float(self.settings.ring_period_s)
        # the running mean's window: (time, residual) rows, room for one ring period at _MIN_STEP_S
        # (a faster stream's mean covers its last rows), and the per-joint sums over the window
        rows = int(self._ring_s / _MIN_STEP_S + 1e-9) + 1 if self._ring_s > 0.0 else 1
        self._window = np.zeros((rows, dof + 1))
        self._sums = np.zeros(dof)
        self._state = np.zeros(_STATE_SIZE)
        self._one_time = np.zeros(1)  # a single sample's time, as walk takes it
        self._sample_shape = (dof,)
        self.reset()

    def reset(self) -> None:
        """Forget the episode: no contact, none counted."""
        st = self._state
        st[:] = 0.0
        st[_END_S] = np.nan
        st[_LAST_ABOVE_S] = -np.inf  # the last sample above the end threshold in the current contact
        st[_LAST_T] = -np.inf
        st[_LAST_LOUD_S] = -np.inf
        self._sums[:] = 0.0
        self._contact: Contact | None = None
        self._contact_version = 0.0

    @property
    def contact(self) -> Contact | None:
        """The current contact (see the class docstring); a new :class:`Contact` only when it changed."""
        st = self._state
        if st[_PHASE] == _NONE:
            return None
        if self._contact is None or self._contact_version != st[_VERSION]:
            end = None if st[_PHASE] == _LASTS else float(st[_END_S])
            self._contact = Contact(
                index=int(st[_INDEX]), start_s=float(st[_START_S]), end_s=end, peak_nm=float(st[_PEAK_NM])
            )
            self._contact_version = float(st[_VERSION])
        return self._contact

    @property
    def level(self) -> float:
        """The latest sample's ``max_j |r_j| / start_j`` over the watched joints (0 after a reset)."""
        return float(self._state[_LEVEL])

    @property
    def count(self) -> int:
        """Contacts begun since the reset."""
        return int(self._state[_COUNT])

    @property
    def active(self) -> bool:
        """Whether a contact lasts (started and not ended)."""
        return bool(self._state[_PHASE] == _LASTS)

    @property
    def ringing(self) -> bool:
        """Whether the last update ended in an ended contact's ring-down (new contacts start on the mean)."""
        st = self._state
        return bool(
            st[_PHASE] != _LASTS and st[_RINGING] != 0.0 and st[_LAST_T] - st[_LAST_LOUD_S] < self._ring_s - 1e-9
        )

    def update(self, time_s: float | ArrayLike, residual: ArrayLike) -> str:
        """Take one sample (``residual`` (dof,) at ``time_s``) or a block ((K, dof) at times (K,)).

        Returns:
            "started" if a contact began in this update, else "ended" if one ended, else "active"
            while one lasts, else "idle". (A block in which one contact ends and the next begins
            says "started".)

        Raises:
            ValueError: a residual of the wrong shape (or an empty block) or not finite, or times that do
                not increase.
        """
        if (
            type(residual) is np.ndarray
            and residual.dtype.type is np.float64
            and residual.dtype.isnative
            and residual.shape == self._sample_shape
            and isinstance(time_s, float)
        ):  # the common step: one float sample at a float time, as the detector gives it
            t = self._one_time
            t[0] = time_s
            r = residual.reshape(1, self.dof)
        else:
            r = np.asarray(residual, dtype=np.float64)
            t = np.atleast_1d(np.asarray(time_s, dtype=np.float64))
            if r.ndim == 1:
                r = r[None, :]
            if r.ndim != 2 or r.shape[1] != self.dof or t.shape != (r.shape[0],):
                raise ValueError(
                    f"residual must be ({self.dof},) or (K, {self.dof}) with K times, got {r.shape} and {t.shape}"
                )
            if r.shape[0] == 0:
                raise ValueError(f"a block must hold at least one sample (K >= 1), got shape {r.shape}")
        code = walk(t, r, self._consts, self._gap_s, self._ring_s, self._state, self._window, self._sums)
        if code == _NOT_FINITE:
            raise ValueError(f"residual and time_s must be finite, got {r.tolist()} at {t.tolist()}")
        if code == _NOT_INCREASING:
            raise ValueError(f"time_s must increase, got {t.tolist()} after {float(self._state[_LAST_T])}")
        return _SAID[code]


@njit(cache=True)
def _fresh(x, j, start, window, head, n):  # pragma: no cover - compiled
    """Whether ``|x|`` rises more than ``start`` above joint ``j``'s largest ``|r_j|`` in the window before it.

    A free ringing decays: its next swing stays within the last period's largest one. A rise of more
    than the start threshold above that is new energy, a new contact.
    """
    if abs(x) <= start:
        return False
    rows = window.shape[0]
    envelope = 0.0
    for back in range(1, n):
        envelope = max(envelope, abs(window[(head - back) % rows, 1 + j]))
    return abs(x) > envelope + start


@njit(cache=True)
def walk(t, r, consts, gap_s, ring_s, state, window, sums):  # pragma: no cover - compiled
    """Advance :class:`ContactEvents`' state machine over the samples ``r`` (K, dof) at times ``t`` (K,).

    Args:
        t: the samples' times, s.
        r: the residual samples, Nm.
        consts: (3, dof): per joint the start and end thresholds (Nm) and 1 where it is watched.
        gap_s: ``min_gap_s``, s.
        ring_s: ``ring_period_s``, s (0: the raw residual is tested, no window is kept).
        state: the state array (the module's slots), updated in place.
        window: (rows, 1 + dof) the running mean's samples (time, residual), a ring buffer.
        sums: (dof,) the residual's sum over the window's samples.

    Returns:
        The index in ``(IDLE, STARTED, ACTIVE, ENDED)`` of what the update says, or -1 (a sample or
        time not finite) or -2 (times that do not increase), with nothing changed.
    """
    k_n, dof = r.shape
    for k in range(k_n):
        if not np.isfinite(t[k]):
            return _NOT_FINITE
        for j in range(dof):
            if not np.isfinite(r[k, j]):
                return _NOT_FINITE
    previous = state[_LAST_T]
    for k in range(k_n):
        if t[k] <= previous:
            return _NOT_INCREASING
        previous = t[k]
    start, end, watched = consts[0], consts[1], consts[2]
    rows = window.shape[0]
    level = 0.0
    for j in range(dof):
        if watched[j] != 0.0:
            level = max(level, abs(r[k_n - 1, j]) / start[j])
    state[_LEVEL] = level
    if state[_PHASE] == _JUST_ENDED:  # the contact that ended is reported once
        state[_PHASE] = _NONE
        state[_VERSION] += 1.0
    said = 0  # IDLE
    for k in range(k_n):
        ti = t[k]
        above_start, above_end, peak = False, False, 0.0
        for j in range(dof):
            if watched[j] != 0.0:
                m = abs(r[k, j])
                above_start = above_start or m > start[j]
                above_end = above_end or m > end[j]
                peak = max(peak, m)
        if above_end:
            state[_LAST_LOUD_S] = ti
        n = 0
        if ring_s > 0.0:  # the sample joins the window; samples older than one period leave it
            n = int(state[_N_WINDOW])
            head = (int(state[_HEAD]) + 1) % rows
            if n == rows:  # full (a stream faster than _MIN_STEP_S): the oldest row is overwritten
                for j in range(dof):
                    sums[j] -= window[head, 1 + j]
                n -= 1
            window[head, 0] = ti
            for j in range(dof):
                window[head, 1 + j] = r[k, j]
                sums[j] += r[k, j]
            n += 1
            while n > 1:
                tail = (head - n + 1) % rows
                if window[tail, 0] > ti - ring_s + 1e-9:
                    break
                for j in range(dof):
                    sums[j] -= window[tail, 1 + j]
                n -= 1
            state[_HEAD], state[_N_WINDOW] = head, n
        if state[_PHASE] != _LASTS:
            begins = above_start
            if ring_s > 0.0 and state[_RINGING] != 0.0:
                if ti - state[_LAST_LOUD_S] < ring_s - 1e-9:  # the ended contact still rings: test the mean
                    begins = False
                    for j in range(dof):
                        if watched[j] != 0.0 and (
                            abs(sums[j]) > start[j] * n or _fresh(r[k, j], j, start[j], window, head, n)
                        ):
                            begins = True
                else:  # quiet for a whole period: the ring-down is over
                    state[_RINGING] = 0.0
            if begins:
                state[_INDEX] = state[_COUNT]
                state[_COUNT] += 1.0
                state[_START_S], state[_END_S], state[_PEAK_NM] = ti, np.nan, peak
                state[_LAST_ABOVE_S] = ti
                state[_PHASE] = _LASTS
                state[_RINGING] = 0.0
                state[_VERSION] += 1.0
                if ring_s > 0.0:  # the contact's mean starts with its first sample
                    state[_N_WINDOW] = 1.0
                    for j in range(dof):
                        sums[j] = r[k, j]
                said = 1  # STARTED
            continue
        if ring_s > 0.0:  # the end test reads the mean over the window (since the start, if shorter)
            above_end = False
            for j in range(dof):
                if watched[j] != 0.0 and abs(sums[j]) > end[j] * n:
                    above_end = True
        if above_end:
            state[_LAST_ABOVE_S] = ti
        if peak > state[_PEAK_NM]:
            state[_PEAK_NM] = peak
            state[_VERSION] += 1.0
        if ti - state[_LAST_ABOVE_S] >= gap_s - 1e-12 and not above_end:
            state[_END_S] = state[_LAST_ABOVE_S]
            state[_PHASE] = _JUST_ENDED
            state[_RINGING] = 1.0 if ring_s > 0.0 else 0.0
            state[_VERSION] += 1.0
            if said != 1:
                said = 3  # ENDED
        elif said == 0:
            said = 2  # ACTIVE
    state[_LAST_T] = t[k_n - 1]
    return said
