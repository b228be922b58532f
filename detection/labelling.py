"""Unsupervised labelling of an experiment's windows (IMU paper Sec. III-C.1).

Each experiment's windows are clustered with K-means (24 clusters: four per motion state of the
protocol, so that transitions get clusters of their own). The cluster whose windows have the
highest mean acceleration magnitude is the collision: its windows get the experiment's material.
As many windows again, drawn at random from the other clusters, become "no collision" examples.
A collision-free experiment gives "no collision" windows only.

The paper leaves the transition windows out of training (Sec. V: "the transition phases were
excluded for training the ANN"): windows that hold part of the collision but fell into another
cluster. Here a "no collision" window lies wholly outside the span of samples that the collision
windows cover together (from the first one's start to the last one's end), which the window ends
alone can tell (``window_samples``); without them every other cluster's window is a candidate, as
in the paper's one-line description.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from detection.base import NO_COLLISION

__all__ = ["LABELLINGS", "Labelled", "kmeans", "label_by_contact", "label_by_onset", "label_experiment"]

# kmeans: the collision cluster is the one with the highest mean acceleration magnitude of its
# windows' signal (time domain); kmeans_spectrum: the highest mean amplitude of its windows' spectra
# (the clustered samples themselves). contact: the simulator's true contact force, every window
# that holds some; onset: the same, only the windows that hold the contact's first moments.
LABELLINGS: tuple[str, ...] = ("kmeans", "kmeans_spectrum", "contact", "onset")


@dataclass(frozen=True)
class Labelled:
    """Windows chosen from one experiment and their labels.

    Attributes:
        collision: indices (into the experiment's windows) labelled with the material.
        no_collision: indices labelled "no collision".
        clusters: cluster of every window.
        collision_cluster: the cluster with the highest mean magnitude (-1 for a collision-free run).
    """

    collision: NDArray[np.int64]
    no_collision: NDArray[np.int64]
    clusters: NDArray[np.int64]
    collision_cluster: int

    def labels(self, material: str) -> tuple[NDArray[np.int64], list[str]]:
        """``(indices, labels)`` of all chosen windows, collision first."""
        idx = np.concatenate((self.collision, self.no_collision))
        return idx, [material] * self.collision.size + [NO_COLLISION] * self.no_collision.size


def kmeans(
    x: NDArray[np.floating], n_clusters: int, rng: np.random.Generator, *, iterations: int = 50
) -> NDArray[np.int64]:
    """Lloyd's K-means with k-means++ seeding; the cluster index of each row of ``x``.

    Clusters that empty out are re-seeded at the point farthest from its centre, so every cluster
    ends non-empty when there are at least ``n_clusters`` distinct rows.
    """
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[0]
    if x.ndim != 2 or n == 0:
        raise ValueError(f"x must be a non-empty (n, d) array, got shape {x.shape}")
    k = min(int(n_clusters), n)
    sq = np.einsum("ij,ij->i", x, x)
    centres = np.empty((k, x.shape[1]))
    centres[0] = x[rng.integers(n)]
    d2 = np.maximum(sq - 2 * x @ centres[0] + centres[0] @ centres[0], 0.0)
    for c in range(1, k):
        total = d2.sum()
        pick = rng.choice(n, p=d2 / total) if total > 0 else rng.integers(n)
        centres[c] = x[pick]
        d2 = np.minimum(d2, np.maximum(sq - 2 * x @ centres[c] + centres[c] @ centres[c], 0.0))
    labels = np.full(n, -1, dtype=np.int64)
    for _ in range(iterations):
        dist = sq[:, None] - 2 * x @ centres.T + np.einsum("ij,ij->i", centres, centres)[None, :]
        new = np.argmin(dist, axis=1)
        if np.array_equal(new, labels):
            break
        labels = new
        counts = np.bincount(labels, minlength=k)
        for c in np.flatnonzero(counts == 0):  # re-seed an empty cluster at the worst-fitted point
            far = int(np.argmax(dist[np.arange(n), labels]))
            labels[far] = c
            counts = np.bincount(labels, minlength=k)
        sums = np.zeros_like(centres)
        np.add.at(sums, labels, x)
        centres = sums / np.maximum(counts, 1)[:, None]
    return labels


def label_experiment(
    features: NDArray[np.floating],
    mean_magnitude: NDArray[np.floating],
    *,
    collision: bool,
    rng: np.random.Generator,
    n_clusters: int = 24,
    no_collision_count: int | None = None,
    ends: NDArray[np.integer] | None = None,
    window_samples: int | None = None,
    rank_by: str = "magnitude",
) -> Labelled:
    """Choose and label windows of one experiment.

    Args:
        features: (W, F) window features (the amplitude spectra).
        mean_magnitude: (W,) mean acceleration magnitude of each window, m/s^2.
        collision: whether the experiment hit something.
        rng: draws the K-means seeds and the "no collision" windows.
        n_clusters: K-means clusters (24 in the paper).
        no_collision_count: "no collision" windows of a collision-free run (default: as many as a
            collision run would give, W / n_clusters).
        ends: (W,) index of each window's last sample; with ``window_samples``, "no collision" windows
            are drawn only from windows wholly outside the collision windows' span.
        window_samples: samples per window.
        rank_by: what makes the collision cluster: "magnitude", the highest mean of
            ``mean_magnitude`` (the acceleration magnitude over each window), or "spectrum", the
            highest mean amplitude of the cluster's spectra (the clustered samples themselves, which
            a slow, large robot motion does not dominate).

    Returns:
        The chosen windows; "no collision" windows never come from the collision cluster.
    """
    f = np.asarray(features)
    m = np.asarray(mean_magnitude, dtype=np.float64)
    if f.ndim != 2 or m.shape != (f.shape[0],):
        raise ValueError(f"features {f.shape} must be (W, F) and mean_magnitude {m.shape} must be (W,)")
    if rank_by not in ("magnitude", "spectrum"):
        raise ValueError(f"rank_by must be 'magnitude' or 'spectrum', got {rank_by!r}")
    if rank_by == "spectrum":
        m = f.mean(axis=1, dtype=np.float64)
    w = f.shape[0]
    if not collision:
        count = min(w, no_collision_count if no_collision_count is not None else max(1, w // n_clusters))
        pick = np.sort(rng.choice(w, size=count, replace=False))
        return Labelled(
            collision=np.zeros(0, dtype=np.int64),
            no_collision=pick.astype(np.int64),
            clusters=np.zeros(w, dtype=np.int64),
            collision_cluster=-1,
        )
    clusters = kmeans(f, n_clusters, rng)
    k = int(clusters.max()) + 1
    sums = np.bincount(clusters, weights=m, minlength=k)
    counts = np.bincount(clusters, minlength=k)
    means = np.where(counts > 0, sums / np.maximum(counts, 1), -np.inf)
    hit = int(np.argmax(means))
    hits = np.flatnonzero(clusters == hit)
    others = np.flatnonzero(clusters != hit)
    if ends is not None and window_samples is not None:
        e = np.asarray(ends, dtype=np.int64)
        if e.shape != (w,):
            raise ValueError(f"ends {e.shape} must be (W,) = ({w},)")
        first, last = e[hits].min() - window_samples + 1, e[hits].max()  # samples the collision windows cover
        clear = (e < first) | (e - window_samples + 1 > last)
        others = others[clear[others]]
    pick = np.sort(rng.choice(others, size=min(hits.size, others.size), replace=False))
    return Labelled(collision=hits, no_collision=pick.astype(np.int64), clusters=clusters, collision_cluster=hit)


def label_by_contact(
    ends: NDArray[np.integer],
    contact: NDArray[np.bool_],
    *,
    window_samples: int,
    rng: np.random.Generator,
    min_contact_samples: int = 10,
) -> Labelled:
    """Label windows from the simulator's ground truth instead of K-means (an alternative to Sec. III-C.1).

    A window holding at least ``min_contact_samples`` samples of contact gets the material, from the
    first millisecond of the contact on, so the network also learns the start of a collision,
    which the paper's K-means labelling leaves out (Sec. V: misclassifications "mainly at the start
    of a classification period"). As many windows that hold no contact at all become "no collision".

    Args:
        ends: (W,) index of each window's last sample.
        contact: (N,) whether the true contact force is positive at each sample.
        window_samples: samples per window.
        rng: draws the "no collision" windows.
        min_contact_samples: contact samples a material window must hold (10: 1 ms at 10 kHz).
    """
    e, held = _contact_held(ends, contact, window_samples)
    return _hits_and_free(np.flatnonzero(held >= min_contact_samples), np.flatnonzero(held == 0), e.size, rng)


def _contact_held(
    ends: NDArray[np.integer], contact: NDArray[np.bool_], window_samples: int
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """``(ends, held)``: the window ends as int64 and the contact samples each window holds."""
    e = np.asarray(ends, dtype=np.int64)
    c = np.concatenate(([0], np.cumsum(np.asarray(contact, dtype=bool), dtype=np.int64)))
    if e.size and (e.max() >= c.size - 1 or e.min() < window_samples - 1):
        raise ValueError(f"window ends must lie in [{window_samples - 1}, {c.size - 2}], got [{e.min()}, {e.max()}]")
    return e, c[e + 1] - c[e + 1 - window_samples]


def _hits_and_free(
    hits: NDArray[np.integer], free: NDArray[np.integer], n_windows: int, rng: np.random.Generator
) -> Labelled:
    """The material windows ``hits`` and as many "no collision" windows drawn from ``free`` (of ``n_windows``)."""
    pick = np.sort(rng.choice(free, size=min(hits.size, free.size), replace=False)) if hits.size else free[:0]
    return Labelled(
        collision=hits.astype(np.int64),
        no_collision=pick.astype(np.int64),
        clusters=np.zeros(n_windows, dtype=np.int64),
        collision_cluster=-1,
    )


def label_by_onset(
    ends: NDArray[np.integer],
    contact: NDArray[np.bool_],
    *,
    window_samples: int,
    rng: np.random.Generator,
    min_contact_samples: int = 10,
) -> Labelled:
    """Label the windows that hold the start of the contact, from the simulator's ground truth.

    The impact is what tells the materials apart; a long press that follows it looks alike on all
    of them, and its release can outweigh a soft impact (the K-means labelling then picks the
    release), so neither is labelled. A window gets the material if it holds the first contact
    sample and at least ``min_contact_samples`` samples from it on: every window position of the
    impact, as the paper's collision cluster holds them. As many windows that hold no contact at
    all become "no collision"; windows that hold only later parts of the contact are left out.

    Args:
        ends: (W,) index of each window's last sample.
        contact: (N,) whether the true contact force is positive at each sample.
        window_samples: samples per window.
        rng: draws the "no collision" windows.
        min_contact_samples: contact samples after the onset a material window must hold (10: 1 ms
            at 10 kHz).
    """
    e, held = _contact_held(ends, contact, window_samples)
    free = np.flatnonzero(held == 0)
    first = np.flatnonzero(np.asarray(contact, dtype=bool))
    if first.size == 0:
        hits = free[:0]
    else:
        onset = int(first[0])
        hits = np.flatnonzero((e >= onset + min_contact_samples - 1) & (e - window_samples + 1 <= onset))
    return _hits_and_free(hits, free, e.size, rng)
