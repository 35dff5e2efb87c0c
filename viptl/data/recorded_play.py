"""Play data recorded on the real setup (``play=recorded``): one file per embodiment.

``python -m viptl.cli.record play --agent robot|human`` writes the files (the format of the
simulator's cached play, :class:`~viptl.data.play.PlayData`); this source reads them, so
perception, the warm start and every method use real play unchanged. A file's SHA-256 is part of
the artefact keys (:meth:`RecordedPlay.fingerprint`): a new recording retrains what depends on it.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from viptl.data.play import PlayData


class RecordedPlay:
    """Reads recorded play.

    Args:
        robot: the robot's play file (``.npz`` with end-effector positions), from
            ``python -m viptl.cli.record play --agent robot``.
        human: the human's play file, from ``python -m viptl.cli.record play --agent human``.
    """

    def __init__(self, robot: str | None = None, human: str | None = None) -> None:
        self.paths = {"robot": robot, "human": human}

    def _path(self, embodiment: str) -> Path:
        if embodiment not in self.paths:
            raise ValueError(f"Unknown embodiment '{embodiment}'; play data exists for 'robot' and 'human'.")
        path = self.paths[embodiment]
        if not path:
            raise ValueError(
                f"play=recorded needs the {embodiment}'s play file: record it with "
                "`python -m viptl.cli.record play --agent "
                f"{embodiment} --minutes 10 --out <file>.npz` and set play.{embodiment}=<file>.npz."
            )
        path = Path(path).expanduser()
        if not path.is_file():
            raise FileNotFoundError(
                f"play.{embodiment}={path} does not exist (record it with python -m viptl.cli.record play)."
            )
        return path

    @staticmethod
    def check_config(section) -> None:
        """Refuse ``play=recorded`` without both recordings, before the run builds anything."""
        source = RecordedPlay(robot=section.get("robot"), human=section.get("human"))
        for embodiment in ("human", "robot"):
            source._path(embodiment)

    @staticmethod
    def fingerprint(settings: dict, embodiment: str) -> str | None:
        """SHA-256 of the recorded file of ``embodiment`` (None when not set): part of the cache key."""
        path = settings.get(embodiment)
        if not path or not Path(path).expanduser().is_file():
            return None
        return hashlib.sha256(Path(path).expanduser().read_bytes()).hexdigest()

    def generate(self, task, backend_factory, embodiment: str) -> PlayData:
        """The recorded play of ``embodiment`` (the task and backend are those it was recorded with)."""
        path = self._path(embodiment)
        try:
            play = PlayData.load(path)
        except Exception as err:  # noqa: BLE001 - not a play file
            raise ValueError(
                f"{path} is not a play recording of python -m viptl.cli.record ({type(err).__name__}: {err})."
            ) from err
        if play.embodiment != embodiment:
            raise ValueError(f"{path} holds the {play.embodiment}'s play, but play.{embodiment} names it.")
        if embodiment == "robot" and play.ee_positions is None:
            raise ValueError(
                f"{path} has no end-effector positions: robot play is recorded with them "
                "(viptl.cli.record play --agent robot)."
            )
        return play
