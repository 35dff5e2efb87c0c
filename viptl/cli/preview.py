"""Write a contact sheet of a task's scene: demo, robot play and human play frames with masks.

    python -m viptl.cli.preview task=rope
    python -m viptl.cli.preview task=wiping play.duration_s=60 --out outputs/preview

Takes the same overrides as ``run.py``. Unless ``play.duration_s`` is given, a short play
(20 s per embodiment) is generated for the sheet instead of the full ten minutes; everything
goes through the artefact cache.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import cv2
import numpy as np
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from viptl.artifacts.chain import Artifacts
from viptl.core.types import Video
from viptl.run.config import register_configs

CONF = Path(__file__).resolve().parents[2] / "conf"
TILE = 128


def _tile(image: np.ndarray) -> np.ndarray:
    if image.dtype == bool:
        image = np.repeat(image[..., None].astype(np.uint8) * 255, 3, axis=-1)
    return cv2.resize(image, (TILE, TILE), interpolation=cv2.INTER_NEAREST)


def _rows(label: str, video: Video, n: int) -> list[np.ndarray]:
    idx = np.linspace(0, len(video) - 1, n).round().astype(int)
    frames = np.concatenate([_tile(video.frames[i]) for i in idx], axis=1)
    rows = [(f"{label} frames", frames)]
    if video.agent_masks is not None:
        rows.append((f"{label} agent masks", np.concatenate([_tile(video.agent_masks[i]) for i in idx], axis=1)))
    out = []
    for text, row in rows:
        row = np.ascontiguousarray(row)
        cv2.putText(row, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 0), 1, cv2.LINE_AA)
        out.append(row)
    return out


def contact_sheet(overrides: list[str], n_columns: int = 8) -> tuple[np.ndarray, str]:
    """The sheet (H, W, 3) uint8 RGB for the config composed from ``overrides``, and the task name."""
    register_configs()
    if not any(o.startswith("play.duration_s=") for o in overrides):
        overrides = [*overrides, "play.duration_s=20"]
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="config", overrides=overrides)
    task = instantiate(cfg.task)
    artifacts = Artifacts.from_config(cfg, task)
    rows = _rows("human demo", artifacts.demo().video, n_columns)
    for embodiment in ("robot", "human"):
        rows += _rows(f"{embodiment} play", artifacts.play(embodiment).video, n_columns)
    return np.concatenate(rows, axis=0), task.name


def main() -> None:
    parser = argparse.ArgumentParser(
        prog="python -m viptl.cli.preview", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("overrides", nargs="*", help="config overrides, as for run.py (task=rope ...)")
    parser.add_argument("--out", default="outputs/preview", help="folder of the PNGs")
    parser.add_argument("--columns", type=int, default=8)
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    sheet, name = contact_sheet(args.overrides, args.columns)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.png"
    cv2.imwrite(str(path), sheet[..., ::-1])
    print(f"wrote {path} ({sheet.shape[1]}x{sheet.shape[0]} px)")


if __name__ == "__main__":
    main()
