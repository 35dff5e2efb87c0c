"""``logger=rerun``: one Rerun recording (``recording.rrd``) per run, written to file as it goes.

Open it with ``rerun <run dir>/recording.rrd``. Two timelines:

* ``trial`` (1, 2, ...): per trial, the executed end-effector path, the waypoints, the best path
  so far and the scalars ``objective``, ``score``, ``best_score``, ``best_objective``,
  ``seconds``, ``effect`` (``task.effect``) with ``effect_threshold`` (the task's success
  threshold) and ``tracking_m``, and a text log line (a demo read from a file has no score:
  those scalars are not logged).
* ``frame``: the N_s time-aligned frame pairs the objective compares, trial after trial: frame
  ``(trial - 1) * N_s + i`` holds demo frame i and robot frame i (downscaled JPEGs) with their
  keypoints drawn over them. Per-trial data is logged at the trial's first frame too, so both
  timelines show everything.

Static (on every timeline): the demo's exemplary end-effector trajectory tau_E (display only: no
method reads it; absent for a demo read from a file), the waypoint box, the robot play's
end-effector positions, and three text documents: the run, the periodicity estimate and the play
data (both embodiments' summaries in one document).

The layout (:func:`blueprint`) gives every view one thing to show: the demo and the robot's
frames with their keypoints; the 3-D paths; the score and best score on [0, 1]; the objective and
best objective; the effect with its success threshold; the trial time (s) and the tracking error
(m) in tabs; one view per text document; the trials' log. Every recording of viptl (application id
``viptl``) opens with it, so a sweep's recordings opened together
(``rerun outputs/multirun/<sweep>/*/recording*.rrd``) share it, each named task / optimizer /
objective / seed.

Entity paths (metres in ``world/``, pixels of the logged image in ``video/``; the names the reader
shares are in :mod:`viptl.recording.layout`)::

    world/exemplary  world/executed  world/best  world/waypoints  world/waypoint_box  world/play
    video/demo  video/demo/keypoints  video/robot  video/robot/keypoints
    scalars/objective  scalars/score  scalars/best_score  scalars/best_objective  scalars/seconds
    scalars/effect  scalars/effect_threshold  scalars/tracking_m
    log  run  periodicity  play

A failed run's recording holds every trial up to the failure. A failed trial (``status`` in
``trials.csv`` other than ok) logs its waypoints, the scalars it has and a warning with its error.
A resumed run writes a new segment, ``recording.2.rrd``, ``recording.3.rrd``, ... with the same
recording id, so ``rerun recording*.rrd`` shows one recording; a segment starts with the run's
static data again, then logs the scalars and waypoints of the trials that ``trials.csv`` has
but the earlier segments lack (written just before a kill), then the new trials.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from viptl.core.types import Rollout
from viptl.objectives.keypoint import progress_indices
from viptl.recording.base import Recorder, RunStart
from viptl.recording.chunks import logged_trials
from viptl.recording.layout import APPLICATION_ID, FIRST_SEGMENT, FRAME, LOG, TRIAL, existing_segments, segment_path
from viptl.run.folder import TrialRecord

# RGB colours
EXEMPLARY, EXECUTED, BEST, WAYPOINT, PLAY = (60, 180, 75), (245, 130, 48), (0, 130, 200), (230, 25, 75), (150, 150, 150)


def keypoint_colours(n: int) -> np.ndarray:
    """(n, 3) uint8 distinct colours, the same for keypoint k in every image of a recording."""
    hues = (np.arange(n) * 180 // max(n, 1)).astype(np.uint8)
    hsv = np.stack([hues, np.full(n, 220, np.uint8), np.full(n, 255, np.uint8)], axis=-1)[None]
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0]


def encode_frame(frame: np.ndarray, size: int, quality: int) -> rr.EncodedImage:
    """An (H, W, 3) uint8 RGB frame as a ``size`` x ``size`` JPEG Rerun image."""
    small = cv2.resize(frame, (size, size), interpolation=cv2.INTER_AREA) if frame.shape[:2] != (size, size) else frame
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(small, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("OpenCV could not encode a frame as JPEG.")
    return rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg")


def box_edges(low: np.ndarray, high: np.ndarray) -> list[np.ndarray]:
    """The 12 edges of the axis-aligned box [low, high] (metres) as 2-point line strips."""
    corners = np.array([[(high if (i >> a) & 1 else low)[a] for a in range(3)] for i in range(8)])
    return [corners[[i, i | (1 << a)]] for i in range(8) for a in range(3) if not (i >> a) & 1]


def markdown_table(values: dict) -> str:
    """A two-column Markdown table of ``values`` (nested values as JSON)."""
    rows = [f"| {k} | {json.dumps(v) if isinstance(v, (dict, list)) else v} |" for k, v in values.items()]
    return "\n".join(["| | |", "|---|---|", *rows])


SERIES = {
    "score": ("score", (0, 130, 200)),
    "best_score": ("best score (the kept execution)", (60, 180, 75)),
    "objective": ("objective", (245, 130, 48)),
    "best_objective": ("best objective", (145, 30, 180)),
    "effect": ("effect", (0, 130, 200)),
    "effect_threshold": ("success threshold", (128, 128, 128)),
    "seconds": ("trial time (s)", (70, 70, 70)),
    "tracking_m": ("tracking error (m)", (230, 25, 75)),
}
"""Per scalar entity under ``scalars/``: its name in the plots' legends and its colour."""


def _series(name: str, *series: str, **settings) -> rrb.TimeSeriesView:
    """A time-series view of the ``scalars/<series>`` entities only."""
    return rrb.TimeSeriesView(origin="scalars", contents=[f"+ $origin/{s}" for s in series], name=name, **settings)


def blueprint() -> rrb.Blueprint:
    """The layout the viewer opens with: every view shows one thing, on its own axis (module doc)."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin="video/demo", name="demo"),
                rrb.Spatial2DView(origin="video/robot", name="robot execution"),
            ),
            rrb.Vertical(
                rrb.Spatial3DView(origin="world", name="end-effector paths (m)"),
                rrb.Horizontal(
                    _series(
                        "score (0-1)",
                        "score",
                        "best_score",
                        axis_y=rrb.ScalarAxis(range=(0.0, 1.0), zoom_lock=True),
                    ),
                    _series("objective", "objective", "best_objective"),
                ),
                rrb.Horizontal(
                    _series("effect and success threshold (task units)", "effect", "effect_threshold"),
                    rrb.Tabs(
                        _series("trial time (s)", "seconds"),
                        _series("tracking error (m)", "tracking_m"),
                    ),
                ),
                row_shares=[3, 2, 2],
            ),
            rrb.Vertical(
                rrb.TextDocumentView(origin="run", name="run"),
                rrb.TextDocumentView(origin="periodicity", name="periodicity"),
                rrb.TextDocumentView(origin="play", name="play data"),
                rrb.TextLogView(origin=LOG, name="trials"),
            ),
            column_shares=[2, 3, 2],
        ),
        rrb.TimePanel(timeline=TRIAL, state="collapsed"),  # the trial slider and play controls only
        rrb.SelectionPanel(state="collapsed"),
        collapse_panels=False,
    )


def play_document(play: dict[str, dict]) -> str:
    """One Markdown document of the play data the run used: a table per embodiment (robot first)."""
    if not play:
        return "This run used no play data."
    order = sorted(play, key=lambda e: (e != "robot", e))
    return "\n\n".join(f"**{embodiment} play**\n\n{markdown_table(play[embodiment])}" for embodiment in order)


class RerunRecorder(Recorder):
    """Writes ``<folder>/<file>`` with the Rerun SDK (no viewer needed).

    Args:
        folder: the run folder.
        file: the recording's file name (segment 1); segment n > 1 is ``<stem>.<n>.rrd``.
        image_size: side in pixels of the logged frames (downscaled from the camera's).
        jpeg_quality: JPEG quality of the logged frames, 1-100.
        frames: record the time-aligned demo/robot frame pairs (False: paths and scalars only).
        max_play_points: at most this many robot play end-effector positions are drawn.
        resumed: whether the run is resumed (given by the experiment): then the recording goes to
            a new segment after the last one in ``folder`` (``recording.rrd`` if there is none);
            otherwise it replaces any recording there (a run that finished no trial), segments included.
        recording_id: the run's id (``run.json``), shared by its segments (given by the experiment).
    """

    def __init__(
        self,
        folder: str | Path,
        file: str = FIRST_SEGMENT,
        image_size: int = 64,
        jpeg_quality: int = 85,
        frames: bool = True,
        max_play_points: int = 3000,
        resumed: bool = False,
        recording_id: str | None = None,
    ) -> None:
        if image_size < 8:
            raise ValueError(f"logger.image_size must be >= 8 pixels, got {image_size}.")
        if not 1 <= jpeg_quality <= 100:
            raise ValueError(f"logger.jpeg_quality must be in 1..100, got {jpeg_quality}.")
        if not file.endswith(".rrd"):
            raise ValueError(f"logger.file must end in .rrd (Rerun's format), got '{file}'.")
        self._first = Path(folder) / file
        self._earlier = existing_segments(self._first) if resumed else []
        if not resumed:  # a new run's recording replaces an earlier one in the folder, segments included
            for n, path in existing_segments(self._first):
                if n > 1:
                    path.unlink()
        self.path = segment_path(self._first, 1 + max((n for n, _ in self._earlier), default=0))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.image_size, self.jpeg_quality, self.frames, self.max_play_points = (
            int(image_size),
            int(jpeg_quality),
            bool(frames),
            int(max_play_points),
        )
        self._stream: rr.RecordingStream | None = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
        self._stream.save(self.path, default_blueprint=blueprint())
        self._run: RunStart | None = None
        self._demo_idx: np.ndarray | None = None

    def _log(self, entity: str, *archetypes, static: bool = False) -> None:
        self._stream.log(entity, *archetypes, static=static)

    def start(self, run: RunStart) -> None:
        self._run = run
        info = run.info
        self._stream.send_recording_name(
            f"{info.get('task')} / {info.get('optimizer')} / {info.get('objective')} / seed {info.get('seed')}"
        )
        self._log("run", rr.TextDocument(markdown_table(info), media_type="text/markdown"), static=True)
        self._log(
            "periodicity", rr.TextDocument(markdown_table(run.periodicity), media_type="text/markdown"), static=True
        )
        self._log("play", rr.TextDocument(play_document(run.play), media_type="text/markdown"), static=True)
        for entity, (label, colour) in SERIES.items():
            self._log(f"scalars/{entity}", rr.SeriesLines(names=label, colors=[colour], widths=2), static=True)
        if run.exemplary is not None:  # a demo read from a file has none
            self._log(
                "world/exemplary",
                rr.LineStrips3D([run.exemplary], colors=[EXEMPLARY], radii=0.002, labels=["exemplary"]),
                static=True,
            )
        low, high = (np.asarray(b, float).reshape(-1, 3) for b in run.waypoint_bounds)
        self._log(
            "world/waypoint_box",
            rr.LineStrips3D(box_edges(low.min(0), high.max(0)), colors=[(200, 200, 200)], radii=0.0007),
            static=True,
        )
        if run.play_ee_positions is not None and len(run.play_ee_positions):
            step = max(1, int(np.ceil(len(run.play_ee_positions) / self.max_play_points)))
            self._log("world/play", rr.Points3D(run.play_ee_positions[::step], colors=[PLAY], radii=0.001), static=True)
        if run.demo_sample_frames is None:
            self._demo_idx = progress_indices(len(run.demo), run.n_samples)
        else:  # the nearest frames to the objective's samples
            self._demo_idx = np.clip(np.rint(run.demo_sample_frames).astype(int), 0, len(run.demo) - 1)

    def trial(
        self,
        record: TrialRecord,
        waypoints: np.ndarray | None,
        rollout: Rollout | None,
        robot_keypoints: np.ndarray | None,
    ) -> None:
        if self._run is None:
            raise RuntimeError("RerunRecorder.trial() before start().")
        n_samples, k = self._run.n_samples, record.trial
        self._stream.set_time(TRIAL, sequence=k)
        self._stream.set_time(FRAME, sequence=(k - 1) * n_samples)
        points = None if waypoints is None else np.asarray(waypoints).reshape(-1, 3)
        if rollout is not None:
            self._log(
                "world/executed",
                rr.LineStrips3D([rollout.ee_positions], colors=[EXECUTED], radii=0.002, labels=[f"trial {k}"]),
            )
            if record.best_trial == k:
                self._log(
                    "world/best",
                    rr.LineStrips3D([rollout.ee_positions], colors=[BEST], radii=0.0025, labels=[f"best: trial {k}"]),
                )
        if waypoints is not None:  # a closed-loop controller's trial has none
            self._log(
                "world/waypoints",
                rr.Points3D(points, colors=[WAYPOINT], radii=0.006, labels=[f"w{i + 1}" for i in range(len(points))]),
            )
        for name in ("objective", "score", "best_score", "best_objective", "seconds", "effect", "tracking_m"):
            value = getattr(record, name)
            if value is not None and np.isfinite(value):  # no score without tau_E, no effect without object state
                self._log(f"scalars/{name}", rr.Scalars(float(value)))
        if record.effect is not None and np.isfinite(record.effect) and self._run.effect_threshold is not None:
            self._log("scalars/effect_threshold", rr.Scalars(float(self._run.effect_threshold)))
        level = "INFO" if record.ok and (rollout is None or rollout.stable) else "WARN"
        self._log(LOG, rr.TextLog(_trial_line(record, rollout), level=level))
        if self.frames and rollout is not None and len(rollout.frames):
            self._trial_frames(k, rollout, robot_keypoints)
        self._stream.reset_time()

    def _trial_frames(self, k: int, rollout: Rollout, robot_keypoints: np.ndarray | None) -> None:
        run, size = self._run, self.image_size
        if run.robot_sample_times is None:
            robot_idx = progress_indices(len(rollout.frames), run.n_samples)
        else:  # the frames nearest in time to the objective's samples
            robot_idx = np.abs(np.asarray(rollout.frame_times)[None, :] - run.robot_sample_times[:, None]).argmin(
                axis=1
            )
        tracks = {
            "demo": (run.demo.frames, self._demo_idx, run.demo_keypoints),
            "robot": (rollout.frames, robot_idx, robot_keypoints),
        }
        for i in range(run.n_samples):
            self._stream.set_time(FRAME, sequence=(k - 1) * run.n_samples + i)
            for name, (frames, idx, keypoints) in tracks.items():
                self._log(f"video/{name}", encode_frame(frames[idx[i]], size, self.jpeg_quality))
                if keypoints is not None:
                    k_ids = np.arange(keypoints.shape[1])
                    self._log(
                        f"video/{name}/keypoints",
                        rr.Points2D(
                            keypoints[idx[i]] * size, colors=keypoint_colours(len(k_ids)), radii=1.5, keypoint_ids=k_ids
                        ),
                    )

    def recorded_trials(self) -> set[int]:
        recorded: set[int] = set()
        for _, path in self._earlier:
            recorded.update(logged_trials(path, LOG))
        return recorded

    def close(self) -> None:
        if self._stream is not None:
            self._stream.flush()
            self._stream.disconnect()
            self._stream = None


def record_replay(
    path: str | Path,
    reference: np.ndarray,
    executed: np.ndarray,
    dt: float,
    frames: np.ndarray,
    frame_times: np.ndarray,
    learned: np.ndarray,
    waypoints: np.ndarray,
    settings: dict,
    image_size: int = 96,
    jpeg_quality: int = 85,
) -> Path:
    """Write the Rerun recording of a replayed skill (``python -m viptl.cli.replay``) to ``path``.

    Timeline ``time`` (seconds since the motion started): the camera frames (``video/robot``),
    the end effector (``world/ee``) and its tracking error (``scalars/tracking_error_mm``).
    Static: the replayed reference (``world/reference``), the executed path (``world/executed``),
    the skill as learned (``world/learned``), its waypoints and the settings (``replay``).

    Args:
        reference, executed: (T, 3) reference and executed end-effector positions, metres, every ``dt`` s.
        frames: (F, H, W, 3) uint8 camera frames at ``frame_times`` (F,) seconds.
        learned: (T', 3) the skill's reference with the settings it was learned with, metres.
        waypoints: (L, 3) its single-period waypoints, metres.
        settings: the replay's record (periods, amplitude, speed, ...), shown as a table.
    """
    path = Path(path)
    stream = rr.RecordingStream(APPLICATION_ID)
    stream.save(
        path,
        default_blueprint=rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial2DView(origin="video", name="camera"),
                rrb.Vertical(
                    rrb.Spatial3DView(origin="world", name="end-effector paths (m)"),
                    rrb.TimeSeriesView(origin="scalars", name="tracking error (mm)"),
                ),
                rrb.TextDocumentView(origin="replay", name="settings"),
            ),
            rrb.TimePanel(timeline="time"),
        ),
    )
    stream.send_recording_name(
        f"replay: {settings.get('periods')} periods, amplitude {settings.get('amplitude')}, "
        f"speed {settings.get('speed')}"
    )
    stream.log("replay", rr.TextDocument(markdown_table(settings), media_type="text/markdown"), static=True)
    stream.log(
        "world/reference",
        rr.LineStrips3D([reference], colors=[EXEMPLARY], radii=0.0015, labels=["replayed reference"]),
        static=True,
    )
    stream.log(
        "world/executed", rr.LineStrips3D([executed], colors=[EXECUTED], radii=0.002, labels=["executed"]), static=True
    )
    stream.log(
        "world/learned", rr.LineStrips3D([learned], colors=[BEST], radii=0.001, labels=["as learned"]), static=True
    )
    stream.log(
        "world/waypoints",
        rr.Points3D(np.asarray(waypoints).reshape(-1, 3), colors=[WAYPOINT], radii=0.006),
        static=True,
    )
    n = min(len(reference), len(executed))
    error_mm = 1000.0 * np.linalg.norm(executed[:n] - reference[:n], axis=1)
    for t, frame in zip(frame_times, frames):
        step = min(int(round(t / dt)), n - 1)
        stream.set_time("time", duration=float(t))
        stream.log("video/robot", encode_frame(frame, image_size, jpeg_quality))
        stream.log("world/ee", rr.Points3D(executed[step : step + 1], colors=[EXECUTED], radii=0.008))
        stream.log("scalars/tracking_error_mm", rr.Scalars(float(error_mm[step])))
    stream.flush()
    stream.disconnect()
    return path


def _trial_line(record: TrialRecord, rollout: Rollout | None) -> str:
    """The text log line of a trial."""
    k = record.trial
    if not record.ok:
        told = "not told to the optimizer" if record.told is None else f"told {record.told:.4f}"
        return (
            f"trial {k} FAILED ({record.status}): {record.error}; {told}; "
            f"best score {_fmt(record.best_score)} (trial {record.best_trial})"
        )
    line = (
        f"trial {k}: objective {record.objective:.4f}, score {_fmt(record.score)}, effect {_fmt(record.effect)}"
        f"{'' if record.success is None else (' (success)' if record.success else ' (no success)')}; "
        f"best score {_fmt(record.best_score)} (trial {record.best_trial})"
    )
    if rollout is None:
        return line + "; execution recorded before a resume (its frames are not in this segment)"
    return line + ("" if rollout.stable else "; simulator unstable")


def _fmt(value: float | None) -> str:
    return "n/a" if value is None or not np.isfinite(value) else f"{value:.3f}"
