"""Seconds per BO proposal (``ask``) at 10, 25 and 50 observations, per GP-based optimizer, 21-D.

    python -m benchmarks.bo_proposal                                  # viptl viptl_paper bo turbo, 1 and 2 threads
    python -m benchmarks.bo_proposal --threads 1 --specs bo "bo:optimizer.refit_every=5"
    python -m benchmarks.bo_proposal --specs viptl --profile viptl    # cProfile of the asks at 50 observations

Figures: ``benchmarks/results/bo_proposal.md``.

Each *spec* is a config option of ``conf/optimizer/`` optionally followed by ``:`` and
comma-separated overrides (``bo:optimizer.n_pool_random=512,optimizer.n_pool_local=512``), so a
changed setting is timed side by side with the default in the same process and on the same
problem; the column "same asks as default" says whether its proposals are bit-identical to those
of the option without overrides (listed earlier), and "same asks as first thread count" whether a
spec proposes the same points at each ``--threads`` count.

The optimizer is composed from ``conf/`` exactly as ``run.py`` composes it (Hydra's compose API)
and its ``_partial_`` factory is called with the wiping task's 21-D waypoint box (7 waypoints x 3)
and a seed, as :func:`viptl.run.experiment.run` does. What the experiment would add:

* ``warm_start`` (viptl, viptl_paper): ready :class:`ImaginedCandidates` (100 candidates,
  ``n_top``'s default) scattered around the problem's optimum, as in
  ``tests/search/helpers.seeded_problem`` — no play data, keypoint model or imagining is
  built (that is part of the run's start, not of a proposal).
* ``objective_form`` (viptl): the synthetic objective's :class:`CompositeForm` with m = 480
  features, the size of the default run's keypoint features (N_s = 10 x 4 periods, K = 6
  keypoints, x and y).

The objective (the same for every optimizer, fixed seed): features ``z(u) = 0.5 + 0.25 tanh(W u +
b)`` of the point ``u`` in the unit cube (W: 480 x 21 Gaussian / sqrt(21)), plus N(0, 1e-3^2)
noise, and value ``-mean |z(u) - z(u*)|`` with ``u*`` a shifted optimum in [0.25, 0.75]^21: a
negative L1 distance of smooth features, as the keypoint objective is.

Protocol: one run of ``max(n) + asks`` ask/tell trials from the optimizer's own proposals (so its
trust region, refit schedule and warm-started hyper-parameters are what a run has); the asks
made with exactly n .. n + asks - 1 observations are the window reported for n. ``ask`` times are
``optimizer.last_ask_seconds``; ``fit s`` is the part of it spent in ``fit_model`` (GP build and
hyper-parameter fit), measured by wrapping the instance's ``fit_model``. A throwaway run of the
first spec up to its first model-based ask comes first, so that one-off initialisation (lazy
imports and set-up in torch, gpytorch and BoTorch) stays out of the tables. The ``load`` column is
the 1-minute load average before and after the row: above the thread count, other processes
shared the cores, and with 2 threads that can make asks several times slower (torch's threads
wait on each other).

The specs' overrides contain ``=``, so this benchmark takes no Hydra overrides of its own.
"""

from __future__ import annotations

import cProfile
import inspect
import io
import os
import pstats
import statistics
import time

import numpy as np
import torch
from hydra.utils import instantiate

from benchmarks.cli import BenchmarkParser
from benchmarks.compose import compose
from viptl.methods.imagined import ImaginedCandidates
from viptl.objectives.base import CompositeForm

#: The wiping task's waypoint box (metres), 7 waypoints: a 21-D search space.
LOW, HIGH = np.array([-0.2, -0.2, 0.42]), np.array([0.2, 0.2, 0.5])
N_WAYPOINTS = 7
#: Features of the default run's keypoint objective: N_s = 10 samples x 4 periods, K = 6, (x, y).
N_FEATURES = 10 * 4 * 6 * 2
DEFAULT_SPECS = ["viptl", "viptl_paper", "bo", "turbo"]


class Problem:
    """The synthetic composite objective of the module doc, on the 21-D waypoint box."""

    def __init__(
        self, seed: int = 0, n_features: int = N_FEATURES, noise: float = 1e-3, n_candidates: int = 100
    ) -> None:
        self.low, self.high = np.tile(LOW, N_WAYPOINTS), np.tile(HIGH, N_WAYPOINTS)
        self.bounds = np.stack([self.low, self.high])
        d = len(self.low)
        rng = np.random.default_rng([seed, 21])
        self.w = rng.normal(size=(n_features, d)) / np.sqrt(d)
        self.b = rng.normal(size=n_features) * 0.5
        self.u_star = rng.uniform(0.25, 0.75, d)
        self.noise = noise
        self._noise_rng = np.random.default_rng([seed, 22])
        self.form = CompositeForm(target=self.features_unit(self.u_star), offset=0.0, weight=1.0 / n_features)
        # Imagined candidates: the optimum plus N(0, 0.08^2), ranked by value plus noise (imperfectly).
        units = np.clip(self.u_star + rng.normal(0.0, 0.08, (n_candidates, d)), 0.0, 1.0)
        values = self.form.value(np.stack([self.features_unit(u) for u in units]))
        order = np.argsort(-(values + 0.5 * values.std() * rng.normal(size=n_candidates)))
        self.candidates = ImaginedCandidates(
            waypoints=(self.low + units[order] * (self.high - self.low)).reshape(n_candidates, N_WAYPOINTS, 3),
            distances=np.sort(-values),
            segments=np.zeros((n_candidates, 10), int),
            displacement=0.0,
            d_seg=0.0,
            n_imagined=n_candidates,
            n_dead_ends=0,
            segment_steps=3,
        )

    def features_unit(self, u: np.ndarray) -> np.ndarray:
        return 0.5 + 0.25 * np.tanh(self.w @ u + self.b)

    def __call__(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """(value, features) of ``x`` (21,) metres; features carry the noise, value is composed of them."""
        z = self.features_unit((np.asarray(x) - self.low) / (self.high - self.low))
        z = z + self.noise * self._noise_rng.normal(size=z.shape)
        return float(self.form.value(z)), z


def parse_spec(spec: str) -> tuple[str, list[str]]:
    name, _, rest = spec.partition(":")
    return name, [o for o in rest.split(",") if o]


def build(name: str, overrides: list[str], problem: Problem, seed: int):
    """The optimizer as run.py builds it: composed from conf/, the partial factory called with bounds and seed.

    Ready candidates stand in for the robot play, so a search that regresses its first warm trial from the play
    (``optimizer.regressed_seed``, viptl's default) starts from the candidates alone here: the regression only
    chooses the first warm point, and what an ask costs does not depend on which point that was.
    """
    cfg = compose([f"optimizer={name}", *overrides])
    if cfg.optimizer.get("regressed_seed") and not any(o.startswith("optimizer.regressed_seed=") for o in overrides):
        cfg = compose([f"optimizer={name}", *overrides, "optimizer.regressed_seed=false"])
    factory = instantiate(cfg.optimizer)
    accepts = inspect.signature(factory).parameters
    extra = {}
    if "warm_start" in accepts:
        extra["warm_start"] = problem.candidates
    if "objective_form" in accepts:
        extra["objective_form"] = problem.form
    return factory(bounds=problem.bounds, seed=seed, **extra)


def run(spec: str, threads: int, windows: list[int], asks: int, seed: int, profile_at: int | None = None):
    """Asks and tells up to max(windows) + asks observations; returns per-n ask and fit seconds and the asks."""
    torch.set_num_threads(threads)
    name, overrides = parse_spec(spec)
    problem = Problem(seed=0)
    opt = build(name, overrides, problem, seed)
    fit_s = {"last": 0.0}
    inner = opt.fit_model

    def timed_fit(*args, **kwargs):
        start = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            fit_s["last"] += time.perf_counter() - start

    opt.fit_model = timed_fit
    wanted = {n for w in windows for n in range(w, w + asks)}
    ask_s, fit_by_n, points = {}, {}, []
    profiler = cProfile.Profile() if profile_at is not None else None
    for n in range(max(windows) + asks):
        fit_s["last"] = 0.0
        profiling = profiler is not None and profile_at <= n < profile_at + asks
        if profiling:
            profiler.enable()
        x = opt.ask()
        if profiling:
            profiler.disable()
        points.append(x)
        if n in wanted:
            ask_s[n], fit_by_n[n] = opt.last_ask_seconds, fit_s["last"]
        value, features = problem(x)
        opt.tell(x, value, features=features)
    stats = None
    if profiler is not None:
        buf = io.StringIO()
        pstats.Stats(profiler, stream=buf).sort_stats("cumulative").print_stats(45)
        stats = buf.getvalue()
    return {
        "ask": ask_s,
        "fit": fit_by_n,
        "points": np.stack(points),
        "best": max(opt.Y),
        "profile": stats,
        "type": type(opt).__name__,
    }


def summary(values: list[float]) -> tuple[float, float, float]:
    return statistics.median(values), float(np.percentile(values, 90)), max(values)


def main() -> None:
    parser = BenchmarkParser(__doc__, overrides=False)
    parser.add_argument("--specs", nargs="+", default=DEFAULT_SPECS, help="optimizer option[:override,...]")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch threads, one table each")
    parser.add_argument("--at", type=int, nargs="+", default=[10, 25, 50], help="observation counts n")
    parser.add_argument("--asks", type=int, default=10, help="successive asks (each followed by a tell) per n")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--profile",
        nargs="*",
        default=[],
        metavar="SPEC",
        help="cProfile these specs' asks at the last n (cumulative, top 45), first thread count only",
    )
    args = parser.parse_args()
    print(
        f"torch {torch.__version__}; {os.cpu_count()} CPUs; {args.asks} asks per n; seconds per ask "
        "(median / p90 / max); fit = seconds of it in fit_model (median); load = 1-min load average before -> "
        "after the row (above the thread count means other processes shared the cores)"
    )
    # The first asks of a process pay one-off costs (lazy imports and initialisation in torch, gpytorch
    # and BoTorch); a throwaway run up to the first model-based ask keeps them out of the tables.
    run(args.specs[0], args.threads[0], [min(args.at)], 1, args.seed)
    by_threads: dict[str, np.ndarray] = {}
    for threads in args.threads:
        print(f"\n### torch threads = {threads}\n")
        print(
            "| spec | class | "
            + " | ".join(f"n={n} ask s | n={n} fit s" for n in args.at)
            + " | best value | same asks as default | same asks as first thread count | load |"
        )
        print("|---|---|" + "---|---|" * len(args.at) + "---|---|---|---|")
        reference: dict[str, np.ndarray] = {}
        profiles = []
        for spec in args.specs:
            name, overrides = parse_spec(spec)
            profile_at = args.at[-1] if (spec in args.profile and threads == args.threads[0]) else None
            load_before = os.getloadavg()[0]
            result = run(spec, threads, args.at, args.asks, args.seed, profile_at)
            load = f"{load_before:.1f} -> {os.getloadavg()[0]:.1f}"
            cells = []
            for n in args.at:
                window = range(n, n + args.asks)
                med, p90, top = summary([result["ask"][k] for k in window])
                fit = statistics.median(result["fit"][k] for k in window)
                cells.append(f"{med:.3f} / {p90:.3f} / {top:.3f} | {fit:.3f}")
            if not overrides:
                reference.setdefault(name, result["points"])
                same = "(reference)"
            elif name in reference:
                ref = reference[name]
                diff = np.abs(ref - result["points"]).max(axis=1)
                first = int(np.argmax(diff > 0)) if np.any(diff > 0) else None
                same = "yes" if first is None else f"no (first differs at ask {first + 1}, max |dx| {diff.max():.3g})"
            else:
                same = "-"
            across = "(reference)"
            if spec in by_threads:
                diff = np.abs(by_threads[spec] - result["points"]).max(axis=1)
                across = (
                    "yes"
                    if not diff.any()
                    else f"no (from ask {int(np.argmax(diff > 0)) + 1}, max |dx| {diff.max():.3g})"
                )
            else:
                by_threads[spec] = result["points"]
            print(
                f"| {spec} | {result['type']} | "
                + " | ".join(cells)
                + f" | {result['best']:.5f} | {same} | {across} | {load} |",
                flush=True,
            )
            if result["profile"]:
                profiles.append((spec, result["profile"]))
        for spec, text in profiles:
            print(f"\n#### cProfile: {spec}, {args.asks} asks from n={args.at[-1]} ({threads} thread(s))\n")
            print(text)


if __name__ == "__main__":
    main()
