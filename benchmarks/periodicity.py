"""Period counting on generated demos with known periods, or on annotated real videos.

    python -m benchmarks.periodicity                        # 20 generated demos per task
    python -m benchmarks.periodicity --tasks wiping --demos 5 demo.jitter_m=0.01
    python -m benchmarks.periodicity --videos ../shared/data/quva-dev
    python -m benchmarks.periodicity --videos ../shared/data/quva-dev periodicity.flow_size=0

Figures: ``benchmarks/results/periodicity.md``.

Generated demos: for each task, ``--demos`` human demos with the default demo config but their own
seed (so their own speed in ``demo.speed_range`` and phase in ``demo.phase_range``) and a number of
periods cycling through 2 ... 6, generated once and kept in the artefact cache
(``paths.cache_dir``) as ``run.py`` does. The benchmark prints the share of demos whose count is
exact and the mean and largest relative error of the period length (true period: the task's
``period_s`` at the demo's speed, ``period_s / speed * fps`` frames), its mean signed error (an
estimator that reads its periods short has a negative one), and the same for the period a run
uses: the estimate refined from the demonstrator's hand (:mod:`viptl.periodicity.hand`; "estimate
kept" counts the demos where the hand could not tell). Targets: exact count on >= 98 % of demos,
period error <= 5 %.

Real videos (``--videos DIR``): every ``DIR/videos/*.mp4`` with ``DIR/annotations/<name>.npy``,
the frame index at the end of each cycle (QUVA Repetition's format; the true count is its
length). Each video is read as ``run.py`` reads ``demo.path`` (square centre crop at
``backend.image_size`` pixels). Per clip: the true and estimated counts, the estimated period
against the median annotated cycle, the confidence and the estimator's time (decoding excluded);
then exact %, off-by-one accuracy (OBOA: |n - n*| <= 1), MAE = mean |n - n*| / n* (a refused
clip counts as n = 0) and the refusals, and the time of a 30 s clip at 30 fps (the longest clip
looped to 900 frames). Targets: OBOA >= 0.85, MAE <= 0.15, at most one refusal.

Cross-validated (``--folds K [K ...]``, with ``--videos``): the clips, sorted by name, are dealt into K
folds (clip i into fold i mod K). Each ``--grid KEY:V1,V2,...`` (repeatable) is a setting to choose;
every combination is run on every clip once. For each fold the combination with the lowest MAE
on the *other* folds (ties: higher OBOA, then the earlier combination) is chosen and scored on the
fold, so no fold is scored by a choice made on it. Prints, per fold, the choice, its MAE where it
was chosen and its figures on the fold; then the held-out figures over all clips, each clip
counted by the choice made without it: the development figure to trust. Without ``--grid`` the
config's estimator is scored per fold (its rules were designed on all the clips).

    python -m benchmarks.periodicity --videos ../shared/data/quva-dev --folds 2 \
        --grid periodicity.peak_tolerance:0.75,0.85,0.95 --grid periodicity.trim_ratio:0.3,0.5,0.7

Other views of the clips (``--views V [V ...]``, with ``--videos``): the same clips seen as a
user's own video might show them — ``centre`` (as ``run.py`` reads ``demo.path``), ``first`` and
``last`` (the left and right squares of a wide frame, top and bottom of a tall one), ``half_rate``
(the centre at every second frame). The annotated count is the truth for every view (a crop that
loses part of the motion still shows the same cycles, or refuses). Prints each clip's count per
view and each view's exact share, OBOA, MAE, refusals and whole-factor errors (a count 1.5 times
the truth or more, or two thirds of it or less). The clips' centre view is what the estimator was
designed on; the other views are a stress test, not a held-out set.

Timings use one OpenCV thread (set OMP_NUM_THREADS=1 too for one core). The estimator is the
config's (``periodicity=selfsim``, the training-free default, unless overridden). The ground truth
is read here only.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from hydra.utils import instantiate

from benchmarks.cli import BenchmarkParser
from benchmarks.compose import compose

LONG_CLIP_FRAMES = 900  # 30 s at 30 fps


def _timed(estimator, frames: np.ndarray):
    """(estimate or the refusal's message, seconds)."""
    start = time.perf_counter()
    try:
        result = estimator.estimate_frames(frames)
    except ValueError as e:
        result = str(e)
    return result, time.perf_counter() - start


# ---------------------------------------------------------------------------- generated demos
def measure(task_name: str, n_demos: int, overrides: list[str]) -> dict:
    from viptl.artifacts.chain import Artifacts
    from viptl.periodicity.hand import refine_with_hand

    exact, errors, refused, seconds = 0, [], 0, []
    signed, hand_signed, hand_kept = [], [], 0
    for k in range(n_demos):
        n_periods = 2 + k % 5
        cfg = compose([f"task={task_name}", f"demo.n_periods={n_periods}", f"demo.seed={100 + k}", *overrides])
        task = instantiate(cfg.task)
        estimator = instantiate(cfg.periodicity)  # periodicity=selfsim by default, as in run.py
        demo = Artifacts.from_config(cfg, task).demo()  # generated once, then read from the artefact cache
        # The demonstrator's period: the task's period at the demo's speed, in video frames (the
        # video also shows the hand settling, so frames / periods would overstate it).
        true_period = task.period_s / demo.speed * demo.video.fps
        est, dt = _timed(estimator, demo.video.frames)
        seconds.append(dt)
        if isinstance(est, str):
            refused += 1
            print(f"  {task_name} demo {k}: {n_periods} periods, speed {demo.speed:.2f}: refused ({est})", flush=True)
            continue
        exact += est.n_periods == demo.true_periods
        errors.append(abs(est.period_frames - true_period) / true_period)
        signed.append(est.period_frames / true_period - 1)
        # The period a run uses: the estimate refined from the hand's masks (viptl.periodicity.hand).
        refined, hand = refine_with_hand(est, demo.video.agent_masks)
        hand_signed.append(refined.period_frames / true_period - 1)
        hand_kept += hand.period_frames is None
        print(
            f"  {task_name} demo {k}: {n_periods} periods, speed {demo.speed:.2f}: counted {est.n_periods}, "
            f"period {est.period_frames:.2f} vs {true_period:.2f} frames ({100 * signed[-1]:+.2f} %), "
            f"from the hand {refined.period_frames:.2f} ({100 * hand_signed[-1]:+.2f} %"
            + (f"; estimate kept: {hand.reason}" if hand.period_frames is None else "")
            + f"), {dt * 1000:.0f} ms",
            flush=True,
        )
    return {
        "demos": n_demos,
        "exact": exact / n_demos,
        "refused": refused,
        "mean_err": float(np.mean(errors)) if errors else float("nan"),
        "max_err": float(np.max(errors)) if errors else float("nan"),
        "bias": float(np.mean(signed)) if signed else float("nan"),
        "hand_bias": float(np.mean(hand_signed)) if hand_signed else float("nan"),
        "hand_mean_err": float(np.mean(np.abs(hand_signed))) if hand_signed else float("nan"),
        "hand_max_err": float(np.max(np.abs(hand_signed))) if hand_signed else float("nan"),
        "hand_kept": hand_kept,
        "ms": 1000 * float(np.mean(seconds)),
    }


def simulated(tasks: list[str], n_demos: int, overrides: list[str]) -> None:
    rows = {task: measure(task, n_demos, overrides) for task in tasks}
    print(
        "\n| task | demos | exact count | refused | mean period error | max period error | mean signed error "
        "| from the hand: mean error | max error | mean signed error | estimate kept | ms per demo |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for task, m in rows.items():
        print(
            f"| {task} | {m['demos']} | {m['exact']:.0%} | {m['refused']} | {m['mean_err']:.2%} | {m['max_err']:.2%} "
            f"| {m['bias']:+.2%} | {m['hand_mean_err']:.2%} | {m['hand_max_err']:.2%} | {m['hand_bias']:+.2%} "
            f"| {m['hand_kept']} | {m['ms']:.0f} |"
        )
    print("\nTargets: exact count on >= 98 % of demos, period error <= 5 %.")


# ---------------------------------------------------------------------------- real videos
def clips(folder: Path) -> list[tuple[Path, np.ndarray]]:
    """(video, annotation) pairs of a QUVA-style folder: videos/NAME.mp4 and annotations/NAME.npy."""
    videos = sorted((folder / "videos").glob("*.mp4"))
    if not videos:
        raise SystemExit(f"No videos/*.mp4 under {folder}.")
    out = []
    for video in videos:
        annotation = folder / "annotations" / f"{video.stem}.npy"
        if not annotation.is_file():
            raise SystemExit(f"{video.name} has no annotation {annotation}.")
        out.append((video, np.asarray(np.load(annotation)).ravel()))
    return out


def summary(true_counts: list[int], counts: list[int | None]) -> dict:
    """exact share, OBOA, MAE (a refusal counts as 0) and refusals of estimated against true counts."""
    t = np.asarray(true_counts, dtype=float)
    c = np.asarray([0 if n is None else n for n in counts], dtype=float)
    ok = np.asarray([n is not None for n in counts])
    return {
        "clips": len(t),
        "exact": float(np.mean(ok & (c == t))),
        "oboa": float(np.mean(ok & (np.abs(c - t) <= 1))),
        "mae": float(np.mean(np.abs(c - t) / t)),
        "refused": int((~ok).sum()),
    }


def real(folder: Path, overrides: list[str]) -> None:
    from viptl.data.video import read_video

    cfg = compose(overrides)
    estimator = instantiate(cfg.periodicity)
    size = int(cfg.backend.image_size)
    print(f"{type(estimator).__name__} on {folder} (frames read as run.py reads demo.path: {size} px square)\n")
    print("| clip | frames | fps | true count | count | period (frames) | true period (median) | confidence | ms |")
    print("|---|---|---|---|---|---|---|---|---|")
    true_counts, counts, seconds, longest = [], [], [], None
    notes = []
    for path, ends in clips(folder):
        video = read_video(path, size)
        est, dt = _timed(estimator, video.frames)
        seconds.append(dt)
        true_counts.append(len(ends))
        cycle = float(np.median(np.diff(ends))) if len(ends) > 1 else float("nan")
        if longest is None or len(video) > len(longest):
            longest = video.frames
        if isinstance(est, str):
            counts.append(None)
            notes.append(f"{path.stem}: refused: {est}")
            print(
                f"| {path.stem} | {len(video)} | {video.fps:.0f} | {len(ends)} | refused | - | {cycle:.1f} | - | "
                f"{dt * 1000:.0f} |"
            )
            continue
        counts.append(est.n_periods)
        print(
            f"| {path.stem} | {len(video)} | {video.fps:.0f} | {len(ends)} | {est.n_periods} | {est.period_frames:.1f} "
            f"| {cycle:.1f} | {est.confidence:.2f} | {dt * 1000:.0f} |",
            flush=True,
        )
    m = summary(true_counts, counts)
    for note in notes:
        print(note)
    looped = np.concatenate([longest] * int(np.ceil(LONG_CLIP_FRAMES / len(longest))))[:LONG_CLIP_FRAMES]
    _, long_dt = _timed(estimator, looped)
    print(
        "\n| clips | exact | OBOA | MAE | refused | mean ms per clip | max ms | "
        f"{LONG_CLIP_FRAMES} frames (30 s at 30 fps) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    print(
        f"| {m['clips']} | {m['exact']:.0%} | {m['oboa']:.2f} | {m['mae']:.3f} | {m['refused']} | "
        f"{1000 * np.mean(seconds):.0f} | {1000 * np.max(seconds):.0f} | {long_dt:.2f} s |"
    )
    print("\nTargets: OBOA >= 0.85, MAE <= 0.15, at most 1 clip refused; under 1 s for 900 frames.")


def fold_of(n_clips: int, folds: int) -> np.ndarray:
    """(n_clips,) the fold of each clip (sorted by name): clip i in fold i mod ``folds``."""
    if not 2 <= folds <= n_clips:
        raise SystemExit(f"--folds must be between 2 and the number of clips ({n_clips}), got {folds}.")
    return np.arange(n_clips) % folds


def grid_combinations(grid: list[str]) -> list[list[str]]:
    """Every combination of ``KEY:V1,V2,...`` settings as Hydra overrides (``[[]]`` for no grid)."""
    axes = []
    for item in grid:
        key, sep, values = item.partition(":")
        if not sep or not key or not values or "=" in key:
            raise SystemExit(f"--grid takes KEY:V1,V2,... (e.g. periodicity.trim_ratio:0.3,0.5), got {item!r}.")
        axes.append([f"{key}={v}" for v in values.split(",")])
    combos: list[list[str]] = [[]]
    for axis in axes:
        combos = [[*c, o] for c in combos for o in axis]
    return combos


def cross_validate(true_counts: list[int], counts: list[list[int | None]], folds: np.ndarray) -> list[dict]:
    """Nested selection: per fold, the combination best on the other folds, scored on the fold.

    Args:
        true_counts: (C,) the annotated counts.
        counts: per combination, (C,) its counts (None: refused).
        folds: (C,) the fold of each clip.

    Returns:
        One dict per fold (``fold``, ``choice`` index, ``tuned``: the choice's figures on the other
        folds, ``held_out``: its figures on the fold), then one for all clips (``fold`` None,
        ``held_out``: each clip counted by the choice made without it).
    """
    true_counts = list(true_counts)
    rows, pooled = [], [None] * len(true_counts)
    for k in sorted(set(folds.tolist())):
        train = np.flatnonzero(folds != k)
        test = np.flatnonzero(folds == k)
        fits = [summary([true_counts[i] for i in train], [c[i] for i in train]) for c in counts]
        choice = min(range(len(counts)), key=lambda j: (fits[j]["mae"], -fits[j]["oboa"], j))
        for i in test:
            pooled[i] = counts[choice][i]
        held = summary([true_counts[i] for i in test], [counts[choice][i] for i in test])
        rows.append({"fold": k, "choice": choice, "tuned": fits[choice], "held_out": held})
    rows.append({"fold": None, "choice": None, "tuned": None, "held_out": summary(true_counts, pooled)})
    return rows


def real_folds(folder: Path, overrides: list[str], fold_counts: list[int], grid: list[str]) -> None:
    from viptl.data.video import read_video

    combos = grid_combinations(grid)
    base = compose(overrides)
    size = int(base.backend.image_size)
    pairs = clips(folder)
    for n_folds in fold_counts:
        fold_of(len(pairs), n_folds)  # refuse a bad count before the work
    videos = [read_video(path, size).frames for path, _ in pairs]
    true_counts = [len(ends) for _, ends in pairs]
    counts = []
    for j, combo in enumerate(combos):
        estimator = instantiate(compose([*overrides, *combo]).periodicity)
        found = []
        for frames in videos:
            est, _ = _timed(estimator, frames)
            found.append(None if isinstance(est, str) else est.n_periods)
        counts.append(found)
        m = summary(true_counts, found)
        print(
            f"  [{j}] {' '.join(combo) or '(the config)'}: all clips MAE {m['mae']:.3f}, OBOA {m['oboa']:.2f}",
            flush=True,
        )
    for n_folds in fold_counts:
        print_folds(folder, combos, cross_validate(true_counts, counts, fold_of(len(pairs), n_folds)), n_folds)


def print_folds(folder: Path, combos: list[list[str]], rows: list[dict], n_folds: int) -> None:
    print(f"\n{n_folds} folds of {folder} (clip i in fold i mod {n_folds}, sorted by name)\n")
    print("| fold | clips | choice | MAE where chosen | exact | OBOA | MAE | refused |")
    print("|---|---|---|---|---|---|---|---|")
    for row in rows:
        h = row["held_out"]
        if row["fold"] is None:
            name, tuned, label = "held out, all clips", "-", "each clip's fold's"
        else:
            name, tuned = str(row["fold"]), f"{row['tuned']['mae']:.3f}"
            label = " ".join(combos[row["choice"]]) or "(the config)"
        print(
            f"| {name} | {h['clips']} | {label} | {tuned} | {h['exact']:.0%} | {h['oboa']:.2f} | {h['mae']:.3f} "
            f"| {h['refused']} |"
        )


VIEWS = ("centre", "first", "last", "half_rate")


def view_frames(frames: np.ndarray, view: str, size: int) -> np.ndarray:
    """(F', size, size, 3) square frames of (F, H, W, 3) ``frames`` seen as ``view`` (module doc)."""
    import cv2

    if view not in VIEWS:
        raise SystemExit(f"Unknown view {view!r}: choose from {', '.join(VIEWS)}.")
    h, w = frames.shape[1:3]
    side = min(h, w)
    offset = {"first": 0, "last": max(h, w) - side}.get(view, (max(h, w) - side) // 2)
    top, left = (0, offset) if w >= h else (offset, 0)
    squares = np.stack(
        [
            cv2.resize(f[top : top + side, left : left + side], (size, size), interpolation=cv2.INTER_AREA)
            for f in frames
        ]
    )
    return squares[::2] if view == "half_rate" else squares


def read_frames(path: Path) -> np.ndarray:
    """(F, H, W, 3) uint8 RGB frames of a video file, uncropped."""
    import cv2

    capture = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, bgr = capture.read()
        if not ok:
            break
        frames.append(bgr[..., ::-1])
    capture.release()
    if not frames:
        raise SystemExit(f"{path} could not be decoded.")
    return np.stack(frames)


def factor_errors(true_counts: list[int], counts: list[int | None]) -> int:
    """How many counts are a whole factor off: >= 1.5 times the truth, or <= 2/3 of it (refusals not included)."""
    return sum(1 for t, n in zip(true_counts, counts) if n is not None and (n >= 1.5 * t or n <= 2 * t / 3))


def real_views(folder: Path, overrides: list[str], views: list[str]) -> None:
    cfg = compose(overrides)
    estimator = instantiate(cfg.periodicity)
    size = int(cfg.backend.image_size)
    for view in views:
        view_frames(np.zeros((1, 8, 8, 3), np.uint8), view, 8)  # refuse an unknown view before the work
    print(f"{type(estimator).__name__} on {folder}, views {', '.join(views)} ({size} px squares)\n")
    print(f"| clip | true count | {' | '.join(views)} |")
    print(f"|---|---|{'---|' * len(views)}")
    true_counts, counts = [], {view: [] for view in views}
    for path, ends in clips(folder):
        raw = read_frames(path)
        true_counts.append(len(ends))
        cells = []
        for view in views:
            est, _ = _timed(estimator, view_frames(raw, view, size))
            counts[view].append(None if isinstance(est, str) else est.n_periods)
            cells.append("refused" if isinstance(est, str) else str(est.n_periods))
        print(f"| {path.stem} | {len(ends)} | {' | '.join(cells)} |", flush=True)
    print("\n| view | clips | exact | OBOA | MAE | refused | whole-factor errors |")
    print("|---|---|---|---|---|---|---|")
    for view in views:
        m = summary(true_counts, counts[view])
        print(
            f"| {view} | {m['clips']} | {m['exact']:.0%} | {m['oboa']:.2f} | {m['mae']:.3f} | {m['refused']} "
            f"| {factor_errors(true_counts, counts[view])} |"
        )


def main() -> None:
    parser = BenchmarkParser(__doc__)
    parser.add_tasks()
    parser.add_argument("--demos", type=int, default=20, help="generated demos per task")
    parser.add_argument(
        "--videos",
        type=Path,
        default=None,
        help="a folder with videos/*.mp4 and annotations/*.npy (cycle ends), e.g. ../shared/data/quva-dev",
    )
    parser.add_argument(
        "--folds",
        type=int,
        nargs="+",
        default=None,
        help="cross-validate over K folds of the clips (--videos); several K: each",
    )
    parser.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY:V1,V2",
        help="a setting chosen per fold on the other folds (repeatable; with --folds)",
    )
    parser.add_argument(
        "--views", nargs="+", default=None, choices=VIEWS, help="count every clip (--videos) in each of these views"
    )
    args = parser.parse_args()
    import cv2

    cv2.setNumThreads(1)  # timings are on one core
    if args.grid and args.folds is None:
        parser.error("--grid chooses settings per fold: give --folds K too.")
    if (args.folds is not None or args.views is not None) and args.videos is None:
        parser.error("--folds and --views count annotated clips: give --videos DIR too.")
    if args.views is not None:
        real_views(args.videos, args.overrides, args.views)
    elif args.folds is not None:
        real_folds(args.videos, args.overrides, args.folds, args.grid)
    elif args.videos is not None:
        real(args.videos, args.overrides)
    else:
        simulated(args.tasks, args.demos, args.overrides)


if __name__ == "__main__":
    main()
