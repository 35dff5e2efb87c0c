"""Training a Transporter on play videos with the agents masked out of the reconstruction loss.

Frame pairs (a, b) are drawn from the play videos of every embodiment given (the human's and the
robot's), both frames from the same episode and at most ``max_offset_s`` apart, so that what
differs between them is what the agent did to the objects. The reconstruction loss ignores the
pixels of the agent in the target frame *and* in the source frame (the agent leaves a hole in
both, and neither must be explained by a keypoint), so tracking the hand or the gripper earns the
model nothing and its keypoints settle on the manipulated object, the same object in both
embodiments' videos.
"""

from __future__ import annotations

import copy
import logging
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from viptl.data.play import PlayData
from viptl.perception.detector import KeypointDetector
from viptl.perception.device import resolve_device
from viptl.perception.images import resize_frames, resize_masks
from viptl.perception.masks import human_mask_source
from viptl.perception.step import TrainingStep, side_by_side_fits
from viptl.perception.transporter import Transporter

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainingReport:
    """What training did: seconds, steps, and the loss at the start and the end (mean of 5 % of steps)."""

    seconds: float
    steps: int
    first_loss: float
    final_loss: float
    losses: np.ndarray  # (steps,) masked reconstruction loss per step
    threads: int = 1  # torch CPU threads it trained with
    resumed_from: int = 0  # the step a checkpoint let training continue from (0: trained from the start)


class FramePairSampler:
    """Random (source, target) frame pairs of the same episode, at most ``max_offset`` frames apart.

    Args:
        frames: (F, S, S, 3) uint8 frames of all play videos, concatenated.
        masks: (F, S, S) bool agent masks, or None to use every pixel.
        episode: (F,) a globally unique episode id per frame (videos do not share ids).
        max_offset: largest frame offset between the two frames of a pair (>= 1).
    """

    def __init__(self, frames: np.ndarray, masks: np.ndarray | None, episode: np.ndarray, max_offset: int) -> None:
        if max_offset < 1:
            raise ValueError(f"max_offset must be >= 1 frame, got {max_offset}.")
        self.frames = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2)  # uint8 (F, 3, S, S)
        self.masks = None if masks is None else torch.from_numpy(np.ascontiguousarray(masks))
        self.episode = np.asarray(episode)
        self.max_offset = int(max_offset)
        # Every frame's episode as the half-open frame range [start, end) of its run.
        run_starts = np.flatnonzero(np.r_[True, self.episode[1:] != self.episode[:-1]])
        run_lengths = np.diff(np.r_[run_starts, len(self.episode)])
        self._episode_start = np.repeat(run_starts, run_lengths)
        self._episode_end = np.repeat(run_starts + run_lengths, run_lengths)
        usable = (self._episode_end - self._episode_start) >= 2
        self._sources = np.flatnonzero(usable)
        if len(self._sources) == 0:
            raise ValueError("Play data has no episode with two frames or more: cannot form frame pairs.")

    def sample(
        self, batch_size: int, rng: np.random.Generator
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """source (B, 3, S, S), target (B, 3, S, S) float in [0, 1], and the union of their masks (B, S, S)
        (None without masks)."""
        a = rng.choice(self._sources, size=batch_size)
        lo = np.maximum(self._episode_start[a], a - self.max_offset)
        hi = np.minimum(self._episode_end[a] - 1, a + self.max_offset)
        b = rng.integers(lo, hi, endpoint=True)
        b = np.where(b == a, np.where(a + 1 <= hi, a + 1, a - 1), b)
        ia, ib = torch.from_numpy(a), torch.from_numpy(b)
        source = self.frames[ia].float() / 255.0
        target = self.frames[ib].float() / 255.0
        if self.masks is None:
            return source, target, None
        return source, target, self.masks[ia] | self.masks[ib]


class TransporterTraining:
    """Trains a :class:`Transporter` on play data and returns a :class:`KeypointDetector`.

    Args:
        n_keypoints: K keypoints.
        sigma: keypoint Gaussian width in normalised units ([-1, 1] spans the image).
        image_size: side in pixels the frames are resized to (square).
        steps: optimisation steps.
        batch_size: frame pairs per step.
        lr: Adam learning rate (cosine-decayed to 5 % over the steps).
        weight_decay: Adam L2 weight decay.
        max_offset_s: largest time between the two frames of a pair, seconds.
        mask_agents: mask the agents out of the loss (the method); False is the ablation.
        embodiments: whose play videos to train on ("human", "robot").
        seed: seeds the initial weights and the pair sampling.
        candidates: how many models the run chooses from: those of ``seed``, ``seed + 1``, ...,
            ``seed + candidates - 1``, each trained (and cached) as if it were the only one, and
            the one whose keypoints best predict the robot's end-effector position on held-out
            robot play is kept (:mod:`viptl.perception.selection`; the artefact chain,
            :class:`viptl.artifacts.chain.Artifacts`, makes the choice). 1 (default): the model of ``seed``.
        human_masks: where the human play's hand masks come from: "recorded" (the video's own,
            as in simulation), "skin" or "mediapipe" (see :mod:`viptl.perception.masks`).
        hand_model_path: the MediaPipe hand landmarker ``.task`` file for ``human_masks="mediapipe"``.
        threads: torch CPU threads while training (default 1; None: torch's default, one per
            core). The weights depend on it: torch's CPU kernels split their sums by thread, and
            over the training's steps the round-off grows into another draw of the model, so
            pinned the model is a function of its settings and the CPU, whatever the machine's
            cores or the run's ``threads``. Part of the model's cache key. With ``2 * threads``
            cores free, the model's two branches train on two threads, the same weights bit for bit
            (:mod:`viptl.perception.step`).
        device: where the model trains and later infers: "auto" (CUDA when
            ``torch.cuda.is_available()``, else the CPU), "cpu", "cuda", or a specific "cuda:N".
            Asking for CUDA where torch reports none is an error here, at construction. Another
            device trains another draw of the same model (its round-off, as for ``threads``);
            it is not part of the model's cache key, so a model trained on a GPU is reused on a
            CPU, and the saved weights load on a CPU. ``<model>.training.json`` in the cache
            records the device and threads a model was trained with.
        checkpoint_every: with a checkpoint file given to :meth:`train`, the training state is
            written there (atomically) every this many steps, and a training that finds one
            continues from it: an interrupted cold start keeps what it did. Not part of the
            model's cache key: the resumed model is the uninterrupted one's.
    """

    def __init__(
        self,
        n_keypoints: int = 6,
        sigma: float = 0.1,
        image_size: int = 64,
        steps: int = 1200,
        batch_size: int = 16,
        lr: float = 1e-3,
        weight_decay: float = 1e-5,
        max_offset_s: float = 2.0,
        mask_agents: bool = True,
        embodiments: Sequence[str] = ("human", "robot"),
        seed: int = 0,
        candidates: int = 1,
        human_masks: str = "recorded",
        hand_model_path: str | None = None,
        threads: int | None = 1,
        device: str = "auto",
        checkpoint_every: int = 100,
    ) -> None:
        if image_size < 8 or image_size % 4:
            raise ValueError(f"perception.image_size must be a multiple of 4 and >= 8 pixels, got {image_size}.")
        if steps < 1 or batch_size < 1:
            raise ValueError(f"perception.steps and perception.batch_size must be >= 1, got {steps} and {batch_size}.")
        if max_offset_s <= 0:
            raise ValueError(f"perception.max_offset_s must be positive (seconds), got {max_offset_s}.")
        unknown = set(embodiments) - {"human", "robot"}
        if not embodiments or unknown:
            raise ValueError(
                f"perception.embodiments must be a non-empty subset of ['human', 'robot'], got {list(embodiments)}."
            )
        if human_masks not in ("recorded", "skin", "mediapipe"):
            raise ValueError(f"perception.human_masks must be 'recorded', 'skin' or 'mediapipe', got {human_masks!r}.")
        if human_masks == "mediapipe" and not hand_model_path:
            raise ValueError(
                "perception.human_masks=mediapipe needs perception.hand_model_path (a local MediaPipe hand landmarker "
                ".task file); or use perception.human_masks=skin."
            )
        self.human_masks = human_masks
        self.hand_model_path = hand_model_path
        self.n_keypoints = int(n_keypoints)
        self.sigma = float(sigma)
        self.image_size = int(image_size)
        self.steps = int(steps)
        self.batch_size = int(batch_size)
        self.lr = float(lr)
        self.weight_decay = float(weight_decay)
        self.max_offset_s = float(max_offset_s)
        self.mask_agents = bool(mask_agents)
        self.embodiments = tuple(embodiments)
        self.seed = int(seed)
        if int(candidates) != candidates or candidates < 1:
            raise ValueError(
                f"perception.candidates must be an integer >= 1 (keypoint models to choose from), got {candidates!r}."
            )
        self.candidates = int(candidates)
        if threads is not None and (int(threads) != threads or threads < 1):
            raise ValueError(
                f"perception.threads must be an integer >= 1 (torch CPU threads while training) or null, "
                f"got {threads!r}."
            )
        self.threads = None if threads is None else int(threads)
        self.device = device
        self.torch_device = resolve_device(device)  # validates; raises if CUDA is asked for and absent
        if int(checkpoint_every) != checkpoint_every or checkpoint_every < 1:
            raise ValueError(f"perception.checkpoint_every must be an integer >= 1 (steps), got {checkpoint_every!r}.")
        self.checkpoint_every = int(checkpoint_every)

    def sampler(self, play: Sequence[PlayData]) -> FramePairSampler:
        """The pair sampler over all ``play`` videos at ``image_size``."""
        frames, masks, episodes = [], [], []
        next_id = 0
        fps = None
        for p in play:
            if fps is not None and p.video.fps != fps:
                raise ValueError(f"Play videos have different frame rates ({fps} and {p.video.fps} fps).")
            fps = p.video.fps
            frames.append(resize_frames(p.video.frames, self.image_size))
            if self.mask_agents:
                masks.append(resize_masks(self._agent_masks(p), self.image_size))
            _, ids = np.unique(p.episode, return_inverse=True)
            episodes.append(ids + next_id)
            next_id += int(ids.max()) + 1
        max_offset = max(1, int(round(self.max_offset_s * fps)))
        masks = np.concatenate(masks) if self.mask_agents else None
        return FramePairSampler(np.concatenate(frames), masks, np.concatenate(episodes), max_offset)

    def _agent_masks(self, play: PlayData) -> np.ndarray:
        if play.embodiment == "human" and self.human_masks != "recorded":
            return human_mask_source(self.human_masks, self.hand_model_path)(play.video.frames)
        if play.video.agent_masks is None:
            hint = " Set perception.human_masks=skin or mediapipe." if play.embodiment == "human" else ""
            raise ValueError(
                f"The {play.embodiment} play video has no agent masks, "
                f"but perception.mask_agents=true needs them.{hint}"
            )
        return play.video.agent_masks

    def train(
        self, play: Sequence[PlayData], progress: bool = True, checkpoint: str | Path | None = None
    ) -> tuple[KeypointDetector, TrainingReport]:
        """Train on ``play`` (one PlayData per embodiment); return the detector and a report.

        Args:
            checkpoint: a file for the training state (None: none is kept). Written every
                ``checkpoint_every`` steps; if it holds a state of this training when called, training
                continues from it and ends with the same model as an uninterrupted one (the same
                device and threads). The caller removes it once the model is saved.
        """
        chosen = [p for p in play if p.embodiment in self.embodiments]
        if not chosen:
            raise ValueError(f"No play data of the embodiments {list(self.embodiments)} was given.")
        sampler = self.sampler(chosen)
        previous_threads = torch.get_num_threads()
        if self.threads:
            torch.set_num_threads(self.threads)
        try:
            return self._train(sampler, progress, None if checkpoint is None else Path(checkpoint))
        finally:
            torch.set_num_threads(previous_threads)

    def _train(
        self, sampler: FramePairSampler, progress: bool, checkpoint: Path | None
    ) -> tuple[KeypointDetector, TrainingReport]:
        torch.manual_seed(self.seed)
        rng = np.random.default_rng(self.seed)
        device = self.torch_device
        model = Transporter(self.n_keypoints, self.sigma)  # initialised on the CPU: the same weights on every device
        model.to(device).train()
        log.info("keypoint model: training on %s (perception.device=%s)", device, self.device)
        opt = torch.optim.Adam(model.parameters(), lr=self.lr, weight_decay=self.weight_decay)
        sched = torch.optim.lr_scheduler.LambdaLR(
            opt, lambda s: 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(s, self.steps) / self.steps))
        )
        # The losses stay on the device and are read back only to be shown: reading every step's
        # loss would wait for the GPU each step.
        losses = torch.empty(self.steps, device=device)
        state = TrainingState(model, opt, sched, losses, rng)
        first = 0 if checkpoint is None else state.resume(checkpoint, self.steps)
        if first:
            log.info("keypoint model: continuing from the checkpoint at step %d/%d (%s)", first, self.steps, checkpoint)
        started = time.perf_counter()
        bar = tqdm(
            range(first, self.steps),
            desc="keypoint model",
            unit="step",
            disable=not progress,
            mininterval=1.0,
            initial=first,
            total=self.steps,
        )
        side_by_side = side_by_side_fits(device, self.threads)
        if side_by_side:
            log.info("keypoint model: the encoder and the keypoint net on two threads, one core each")
        with TrainingStep(model, side_by_side, self.threads) as training_step:
            for step in bar:
                source, target, mask = (
                    None if t is None else t.to(device, non_blocking=True) for t in sampler.sample(self.batch_size, rng)
                )
                losses[step] = training_step(source, target, mask)
                opt.step()
                sched.step()
                if checkpoint is not None and (step + 1) % self.checkpoint_every == 0 and step + 1 < self.steps:
                    state.save(checkpoint, step + 1, self.steps)
                if step % 20 == 0 and progress:
                    bar.set_postfix(loss=f"{losses[max(0, step - 19) : step + 1].mean().item():.5f}")
                if (step + 1) % max(1, self.steps // 10) == 0:
                    log.info(
                        "keypoint model: step %d/%d, loss %.5f, %.0f s",
                        step + 1,
                        self.steps,
                        losses[max(0, step - 49) : step + 1].mean().item(),
                        time.perf_counter() - started,
                    )
        losses = losses.cpu().numpy().astype(np.float64)
        bar.close()
        model.eval()
        window = max(1, self.steps // 20)
        report = TrainingReport(
            seconds=time.perf_counter() - started,
            steps=self.steps,
            first_loss=float(losses[:window].mean()),
            final_loss=float(losses[-window:].mean()),
            losses=losses,
            threads=torch.get_num_threads(),
            resumed_from=first,
        )
        return KeypointDetector(model, self.image_size, device=device), report


class TrainingState:
    """Everything a training's next steps depend on: weights, optimiser and schedule, losses so far, the pair
    sampler's random state (and torch's).

    A checkpoint is one ``torch.save`` file, written to a temporary file beside it and renamed into
    place, so a kill leaves the previous checkpoint or the new one, never half of one.
    """

    FORMAT = 1

    def __init__(self, model, optimizer, scheduler, losses: torch.Tensor, rng: np.random.Generator) -> None:
        self.model, self.optimizer, self.scheduler, self.losses, self.rng = model, optimizer, scheduler, losses, rng

    def save(self, path: Path, step: int, steps: int) -> None:
        """Write the state after ``step`` of ``steps`` steps to ``path`` atomically."""
        state = {
            "format": self.FORMAT,
            "step": int(step),
            "steps": int(steps),
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "losses": self.losses[:step].cpu(),
            "numpy_rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
        }
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        try:
            with open(tmp, "wb") as f:
                torch.save(state, f)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)

    def resume(self, path: Path, steps: int) -> int:
        """Load the state in ``path`` if it is one of this training (``steps`` steps); the step to continue from.

        0 when there is none; a file that cannot be read, or is another training's, is logged and
        deleted, and training starts from step 0.
        """
        if not path.is_file():
            return 0
        initial = copy.deepcopy(self._snapshot())  # restored if the checkpoint fails half-way through loading
        try:
            state = torch.load(path, map_location="cpu", weights_only=False)
            if state.get("format") != self.FORMAT or state.get("steps") != steps or not 0 < state["step"] < steps:
                raise ValueError(f"it is not a checkpoint of this {steps}-step training")
            device = self.losses.device
            self.model.load_state_dict(state["model"])
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])
            self.losses[: state["step"]] = state["losses"].to(device)
            self.rng.bit_generator.state = state["numpy_rng"]
            torch.set_rng_state(state["torch_rng"])
        except Exception as error:  # noqa: BLE001 - any unreadable checkpoint only costs the steps it held
            log.warning("keypoint model: the checkpoint %s cannot be used (%s); training from step 0", path, error)
            self._restore(initial)
            path.unlink(missing_ok=True)
            return 0
        return int(state["step"])

    def _snapshot(self) -> dict:
        return {
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "numpy_rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
        }

    def _restore(self, snapshot: dict) -> None:
        self.model.load_state_dict(snapshot["model"])
        self.optimizer.load_state_dict(snapshot["optimizer"])
        self.scheduler.load_state_dict(snapshot["scheduler"])
        self.rng.bit_generator.state = snapshot["numpy_rng"]
        torch.set_rng_state(snapshot["torch_rng"])
