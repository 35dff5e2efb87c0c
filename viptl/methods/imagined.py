"""Imagined trajectories: robot play stitched into single periods that look like the demo.

The optimiser's warm start (ViPTL step 6). The robot's play video comes with the end effector's
position at every frame. It is cut into segments of ``segment_steps`` = T_s frames that do not
cross an episode reset. An imagined trajectory is a sequence of ``n_segments`` = N segments
drawn at random, where each segment must start within ``d_seg`` of where the previous one ended
(rejection sampling: a draw that does not join is rejected; drawing uniformly among the
segments that join, as done here, is the same distribution without the wasted draws). Its
*imagined video* is the concatenation of the segments' play frames, represented by their
keypoints, so it costs no simulation.

Time scale (T_s derived from the demo's period). A segment's T_s frames span T_s - 1 frame
intervals of play. Segment k + 1 starts within ``d_seg`` of the position of segment k's *last*
frame, so the join frame is, in position, shown twice: N segments cover N * (T_s - 1) play frame
intervals, i.e. N * (T_s - 1) / fps_play seconds of robot motion, and the candidate's waypoints
(at progress 0 .. 1 of the N * T_s imagined frames) span exactly that stretch. The candidate is
executed as one rDMP period, so it should span one demo period of play: P = the estimated demo
period in seconds x fps_play, in play frames
(:attr:`~viptl.methods.warm_start.WarmStartData.period_frames`). With
``segment_steps=None`` (the default) T_s = max(2, 1 + floor(P / N + 1/2)) (P / N rounded half
up), so N * (T_s - 1) is within N / 2 frames of P (e.g. P = 20 frames, N = 10: T_s = 3, 20
intervals = 2 s at 10 fps). ``segment_steps=10`` is the paper's literal setting (with N = 10:
90 intervals, 9 s of play squeezed into one period).

Displacement scale (``λ_disp``): the median, over every segment of the play data, of the
end effector's straight-line travel ``||p(s + T_s - 1) - p(s)||`` within the segment, in metres.
It is what one segment typically moves. Segments join when the gap between one's end and the
next's start is at most ``d_seg = d_seg_fraction * λ_disp`` (1/6 by default), so an imagined
trajectory never jumps by more than a small fraction of a segment's own motion.

Each of the ``n_imagined`` trajectories is scored against the demo's single-period clip V_H*
with the keypoint distance D (``samples_per_period`` frames at equal fractions of progress
through both videos, see :func:`viptl.objectives.keypoint.keypoint_distance`); the ``n_top``
closest become initial candidates. A candidate's L waypoints are its end-effector positions at
progress fractions ``(i - 1) / (L - 1)``, i = 1..L (where the rDMP places ``v_1 .. v_L`` in a
period), clipped to the waypoint bounds.

Here: :class:`ImaginedTrajectories` (how they are made and scored, from the run's
:class:`~viptl.methods.warm_start.WarmStartData`), :class:`ImaginedCandidates` (the ``n_top``
closest, best first, and what is saved of them) and :func:`imagine_for_bounds` (the candidates
for a run's waypoint bounds, or ready ones checked against them).
"""

from __future__ import annotations

import copy
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from viptl.methods.warm_start import WarmStartData
from viptl.objectives.keypoint import progress_indices

log = logging.getLogger(__name__)

__all__ = [
    "ImaginedCandidates",
    "ImaginedTrajectories",
    "displacement_scale",
    "imagine_for_bounds",
    "segment_starts",
]


@dataclass(frozen=True)
class ImaginedCandidates:
    """The warm start's initial candidates, best first.

    Attributes:
        waypoints: (C, L, 3) waypoints of each candidate, metres.
        distances: (C,) keypoint distance D of each candidate's imagined video to V_H*, ascending.
        segments: (C, N) first play frame of each of the candidate's segments.
        displacement: λ_disp, the median travel of a segment, metres.
        d_seg: the largest gap allowed between consecutive segments, metres.
        n_imagined: how many imagined trajectories were scored.
        n_dead_ends: sequences abandoned because no segment started near the last one's end.
        segment_steps: T_s actually used, play frames per segment.
        period_frames: P, the demo period in play frames (what a derived T_s follows).
        segment_steps_derived: whether T_s was derived from P (False: set in the config).
    """

    waypoints: np.ndarray
    distances: np.ndarray
    segments: np.ndarray
    displacement: float
    d_seg: float
    n_imagined: int
    n_dead_ends: int
    segment_steps: int
    period_frames: float | None = None
    segment_steps_derived: bool = False

    @property
    def points(self) -> np.ndarray:
        """(C, 3 L) float64 search points: each candidate's waypoints flattened ``[x1, y1, z1, x2, ...]``, metres."""
        return self.waypoints.reshape(len(self.waypoints), -1).astype(float)

    @property
    def span_frames(self) -> int:
        """Play frame intervals a candidate covers: N * (T_s - 1) (the join frames count once)."""
        return int(self.segments.shape[1] * (self.segment_steps - 1))

    def summary(self) -> dict:
        """JSON-ready figures for the run folder."""
        return {
            "candidates": int(len(self.distances)),
            "imagined": self.n_imagined,
            "dead_ends": self.n_dead_ends,
            "segment_steps": self.segment_steps,
            "segment_steps_derived": self.segment_steps_derived,
            "span_frames": self.span_frames,
            "period_frames": self.period_frames,
            "displacement_m": self.displacement,
            "d_seg_m": self.d_seg,
            "best_distance": float(self.distances[0]),
            "median_distance": float(np.median(self.distances)),
        }

    def save(self, path: str | Path, n_warm: int) -> Path:
        """Writes ``path`` (.npz): waypoints (C, L, 3) m, distances (C,), segments (C, N) first play
        frames, segment_steps (T_s used), segment_steps_derived, span_frames (N (T_s - 1)),
        period_frames (P in play frames, NaN if unknown) and n_warm (how many of them the first
        trials ran)."""
        path = Path(path)
        np.savez_compressed(
            path,
            waypoints=self.waypoints,
            distances=self.distances,
            segments=self.segments,
            segment_steps=np.array(self.segment_steps),
            span_frames=np.array(self.span_frames),
            period_frames=np.array(np.nan if self.period_frames is None else self.period_frames),
            segment_steps_derived=np.array(self.segment_steps_derived),
            n_warm=np.array(n_warm),
        )
        return path


def segment_starts(episode: np.ndarray, segment_steps: int) -> np.ndarray:
    """(S,) first frames ``s`` of every segment ``s .. s + segment_steps - 1`` inside one episode."""
    episode = np.asarray(episode)
    n = len(episode) - segment_steps + 1
    if n < 1:
        return np.empty(0, dtype=int)
    # resets[f]: how many episode changes happen up to frame f; a segment must contain none.
    resets = np.concatenate([[0], np.cumsum(episode[1:] != episode[:-1])])
    return np.flatnonzero(resets[segment_steps - 1 : segment_steps - 1 + n] == resets[:n])


def displacement_scale(ee_positions: np.ndarray, starts: np.ndarray, segment_steps: int) -> float:
    """λ_disp: the median straight-line travel (metres) of the end effector within a segment."""
    travel = np.linalg.norm(ee_positions[starts + segment_steps - 1] - ee_positions[starts], axis=1)
    return float(np.median(travel))


class ImaginedTrajectories:
    """Builds and scores imagined trajectories from robot play (see the module docstring).

    Args:
        n_segments: N, segments per imagined trajectory.
        segment_steps: T_s, play frames per segment (>= 2); ``None``: derived from the demo's
            period, T_s = max(2, 1 + round(P / N)) (see the module docstring and
            :meth:`segment_steps_for`).
        n_imagined: imagined trajectories scored.
        n_top: the closest ``n_top`` become initial candidates.
        d_seg_fraction: d_seg / λ_disp.
        samples_per_period: frames compared between an imagined video and V_H* (N_s for one period).
        max_dead_ends: give up (with an error saying what to change) after this many abandoned sequences.
    """

    def __init__(
        self,
        n_segments: int = 10,
        segment_steps: int | None = None,
        n_imagined: int = 5000,
        n_top: int = 100,
        d_seg_fraction: float = 1.0 / 6.0,
        samples_per_period: int = 10,
        max_dead_ends: int = 100_000,
    ) -> None:
        checks = [
            ("n_segments", n_segments, 1),
            ("n_imagined", n_imagined, 1),
            ("n_top", n_top, 1),
            ("samples_per_period", samples_per_period, 2),
            ("max_dead_ends", max_dead_ends, 0),
        ]
        if segment_steps is not None:
            checks.append(("segment_steps", segment_steps, 2))
        for name, value, low in checks:
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                extra = " (or null: derived from the demo's period)" if name == "segment_steps" else ""
                raise ValueError(f"optimizer.imagined.{name} must be an integer >= {low}{extra}, got {value!r}.")
        if n_top > n_imagined:
            raise ValueError(f"optimizer.imagined.n_top ({n_top}) cannot exceed n_imagined ({n_imagined}).")
        if not d_seg_fraction > 0:
            raise ValueError(f"optimizer.imagined.d_seg_fraction must be > 0, got {d_seg_fraction!r}.")
        self.n_segments = int(n_segments)
        self.segment_steps: int | None = None if segment_steps is None else int(segment_steps)
        self.n_imagined = int(n_imagined)
        self.n_top = int(n_top)
        self.d_seg_fraction = float(d_seg_fraction)
        self.samples_per_period = int(samples_per_period)
        self.max_dead_ends = int(max_dead_ends)

    def segment_steps_for(self, period_frames: float) -> int:
        """T_s for a demo period of ``period_frames`` = P robot-play frames.

        The configured ``segment_steps`` if set; otherwise ``max(2, 1 + floor(P / N + 1/2))``, so
        that a candidate's N * (T_s - 1) frame intervals are within N / 2 frames of P.

        Raises:
            ValueError: if T_s is derived and P is not a positive number.
        """
        if self.segment_steps is not None:
            return self.segment_steps
        if not (math.isfinite(period_frames) and period_frames > 0):
            raise ValueError(
                f"Cannot derive optimizer.imagined.segment_steps from a demo period of {period_frames!r} play frames; "
                "set optimizer.imagined.segment_steps to an integer >= 2."
            )
        return max(2, 1 + math.floor(period_frames / self.n_segments + 0.5))

    def at_time_scale(self, period_frames: float) -> "ImaginedTrajectories":
        """A copy whose ``segment_steps`` is :meth:`segment_steps_for` ``period_frames`` (always set)."""
        fixed = copy.copy(self)
        fixed.segment_steps = self.segment_steps_for(period_frames)
        return fixed

    def _fixed_steps(self) -> int:
        if self.segment_steps is None:
            raise ValueError(
                "optimizer.imagined.segment_steps is derived from the demo's period: call at_time_scale(period_frames) "
                "first (imagine() does), or set segment_steps."
            )
        return self.segment_steps

    def stitch(
        self, ee_positions: np.ndarray, episode: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, float, float, int]:
        """Draw ``n_imagined`` segment sequences (``segment_steps`` must be set: see :meth:`at_time_scale`).

        Returns:
            ``(segments, displacement, d_seg, dead_ends)``: segments (n_imagined, N) first play
            frames; λ_disp and d_seg in metres; the number of abandoned sequences.
        """
        steps = self._fixed_steps()
        ee_positions = np.asarray(ee_positions, dtype=float)
        starts = segment_starts(episode, steps)
        if len(starts) < 2:
            raise ValueError(
                f"The robot play has {len(starts)} segments of {steps} frames inside an episode; "
                "record longer play (play.duration_s) or lower optimizer.imagined.segment_steps."
            )
        displacement = displacement_scale(ee_positions, starts, steps)
        if displacement <= 0:
            raise ValueError("The robot play never moves the end effector, so it cannot be stitched into trajectories.")
        d_seg = self.d_seg_fraction * displacement
        tree = cKDTree(ee_positions[starts])
        # followers[i]: indices (into starts) of the segments that may follow segment i.
        followers = tree.query_ball_point(ee_positions[starts + steps - 1], r=d_seg)
        out = np.empty((self.n_imagined, self.n_segments), dtype=int)
        dead_ends = 0
        m = 0
        while m < self.n_imagined:
            seq = [int(rng.integers(len(starts)))]
            while len(seq) < self.n_segments:
                options = followers[seq[-1]]
                if not options:
                    break
                seq.append(int(options[rng.integers(len(options))]))
            if len(seq) < self.n_segments:
                dead_ends += 1
                if dead_ends > self.max_dead_ends:
                    raise ValueError(
                        f"Could not stitch {self.n_segments} segments within d_seg = {d_seg * 1000:.1f} mm "
                        f"({dead_ends} dead ends): raise optimizer.imagined.d_seg_fraction or record more play."
                    )
                continue
            out[m] = starts[seq]
            m += 1
        return out, displacement, d_seg, dead_ends

    def frame_indices(self, segments: np.ndarray) -> np.ndarray:
        """(M, N * T_s) play frames of the imagined videos of ``segments`` (M, N)."""
        offsets = np.arange(self._fixed_steps())
        return (segments[:, :, None] + offsets).reshape(len(segments), -1)

    def distances(self, frames: np.ndarray, data: WarmStartData) -> np.ndarray:
        """(M,) keypoint distance D of each imagined video (frames (M, N * T_s)) to V_H*."""
        n = self.samples_per_period
        imagined = data.play_keypoints[frames[:, progress_indices(frames.shape[1], n)]]  # (M, n, K, 2)
        cycle = data.cycle_keypoints  # V_H* from phase 0 to 1, like the imagined video's one period of play
        clip = cycle[progress_indices(len(cycle), n)]  # (n, K, 2)
        return np.abs(imagined - clip[None]).sum(axis=-1).mean(axis=(1, 2))

    def imagine(
        self, data: WarmStartData, n_waypoints: int, low: np.ndarray, high: np.ndarray, seed: int
    ) -> ImaginedCandidates:
        """The ``n_top`` imagined trajectories closest to V_H*, as waypoints.

        T_s is ``segment_steps`` if set, else derived from ``data.play_period_frames`` (see the
        module docstring); the result records the T_s used.

        Args:
            data: robot play and the demo's single-period clip.
            n_waypoints: L.
            low, high: (3,) waypoint bounds in metres; waypoints are clipped to them.
            seed: seed of the segment draws.
        """
        started = time.perf_counter()
        derived = self.segment_steps is None
        period = data.play_period_frames
        if derived and data.period_frames is None:
            log.warning(
                "imagined trajectories: no demo period in play frames was given; deriving T_s from the clip's "
                "length (%d frames), i.e. assuming the demo and the play have the same frame rate",
                len(data.clip_keypoints),
            )
        fixed = self.at_time_scale(period)
        rng = np.random.default_rng(seed)
        segments, displacement, d_seg, dead_ends = fixed.stitch(data.ee_positions, data.episode, rng)
        frames = fixed.frame_indices(segments)
        dist = fixed.distances(frames, data)
        order = np.argsort(dist, kind="stable")[: self.n_top]
        chosen = frames[order]
        waypoint_frames = chosen[:, progress_indices(chosen.shape[1], n_waypoints)]  # (C, L)
        waypoints = np.clip(data.ee_positions[waypoint_frames], low, high)
        result = ImaginedCandidates(
            waypoints=waypoints,
            distances=dist[order],
            segments=segments[order],
            displacement=displacement,
            d_seg=d_seg,
            n_imagined=self.n_imagined,
            n_dead_ends=dead_ends,
            segment_steps=fixed.segment_steps,
            period_frames=period,
            segment_steps_derived=derived,
        )
        log.info(
            "imagined trajectories: %d from %d segments of T_s=%d frames "
            "(%s; a candidate spans %d play frame intervals, "
            "demo period %.1f play frames; λ_disp %.1f mm, d_seg %.1f mm, %d dead ends); "
            "top %d: D %.4f .. %.4f (median of all %.4f), %.1f s",
            self.n_imagined,
            self.n_segments,
            fixed.segment_steps,
            "derived from the demo period" if derived else "set",
            result.span_frames,
            period,
            displacement * 1000,
            d_seg * 1000,
            dead_ends,
            self.n_top,
            result.distances[0],
            result.distances[-1],
            float(np.median(dist)),
            time.perf_counter() - started,
        )
        return result


def imagine_for_bounds(
    bounds: np.ndarray,
    warm_start: "WarmStartData | ImaginedCandidates | Callable[[], WarmStartData] | None",
    imagined: ImaginedTrajectories,
    seed: int,
    option: str,
) -> ImaginedCandidates:
    """The imagined candidates of a run whose parameters are L waypoints, flattened.

    Args:
        bounds: (2, 3 L) bounds of the flattened waypoints ``[x1, y1, z1, x2, ...]``, metres; every
            waypoint must have the same box.
        warm_start: the run's robot play and demo clip (:class:`WarmStartData`), a callable
            returning it (called once, here), or ready :class:`ImaginedCandidates` of L waypoints
            (used as they are: tests, or candidates of an earlier run).
        imagined: how the imagined trajectories are made and scored.
        seed: seed of the segment draws.
        option: the optimizer's config option, for error messages.

    Raises:
        ValueError: if ``warm_start`` is missing, or the bounds or the ready candidates do not fit.
    """
    if warm_start is None:
        raise ValueError(
            f"optimizer={option} needs the robot play data and the demo's single period to imagine trajectories "
            "(viptl.run.experiment.run passes them); for BO without a warm start use optimizer=bo."
        )
    bounds = np.asarray(bounds, dtype=float)
    if bounds.ndim != 2 or bounds.shape[0] != 2 or bounds.shape[1] % 3:
        raise ValueError(f"optimizer={option} needs waypoint bounds of shape (2, 3 L), got {bounds.shape}.")
    n_waypoints = bounds.shape[1] // 3
    low, high = bounds[0].reshape(n_waypoints, 3), bounds[1].reshape(n_waypoints, 3)
    if not (np.allclose(low, low[0]) and np.allclose(high, high[0])):
        raise ValueError(f"optimizer={option} expects the same box for every waypoint (the task's waypoint bounds).")
    if isinstance(warm_start, ImaginedCandidates):
        if warm_start.waypoints.shape[1:] != (n_waypoints, 3):
            raise ValueError(
                f"The ready imagined candidates have waypoints of shape {warm_start.waypoints.shape}, the bounds "
                f"need (C, {n_waypoints}, 3)."
            )
        return warm_start
    data = warm_start() if callable(warm_start) else warm_start
    return imagined.imagine(data, n_waypoints, low[0], high[0], seed=seed)
