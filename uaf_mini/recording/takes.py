"""What a recording records, and which takes a dataset folder has decided.

The settings of one recording run (:class:`RecordingSettings`) and the few
reads of a folder's state that both the recorder (:mod:`.record`) and the
sharded recording (:mod:`.shards`) need.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from uaf_mini.dataset.metadata import load_skipped_takes

#: At most this many takes per requested episode before the recorder gives up.
MAX_TAKES_PER_EPISODE = 4
#: Where a sharded recording (``--workers N``) keeps its shards until they are merged.
SHARDS_DIR = ".shards"


@dataclass(frozen=True)
class RecordingSettings:
    """What one recording run records: the arguments of :func:`record_dataset`, resolved and checked.

    Attributes:
        task: ``sort_cans`` or ``cube_in_box``.
        root: The dataset folder.
        n_episodes: Episodes wanted.
        scale: Name of the scale.
        seed: Dataset seed.
        image_size: ``(height, width)`` of the six cameras.
        fps: Recording rate.
        use_videos: Store cameras as video instead of PNG.
        repo_id: lerobot repo id stored in the dataset.
        progress: Show a progress bar.
        env_options: Extra options for :func:`uaf_mini.make_env` (JSON-able).
        keep_failed: Write failed takes into the dataset too.
        dart_noise: Standard deviation (rad) of the DART noise injected into the executed arm
            targets (:class:`uaf_mini.teleop.dart.ActionNoise`); 0: none. The labels stay the
            operator's own actions.
        carry_clearance: The operator's :attr:`~uaf_mini.teleop.operator.OperatorStyle.carry_clearance`
            (m); ``None``: its default.
        command: The command line, stored in ``meta/uaf_recording.json``.
        takeover: For a DAgger round (:class:`Takeover`): what identifies the policy that begins
            the takes from episode ``takeover["from_episode"]`` on (JSON-able); ``None``: the
            operator records every take from its start.
        first_take: The first take to record (a shard of a sharded recording starts later).
        stop_take: ``None``: record takes until ``n_episodes`` succeeded, giving up after
            :data:`MAX_TAKES_PER_EPISODE` takes per episode. A number: record every take
            before it, whatever the outcome (a shard's fixed range of takes).
    """

    task: str
    root: Path
    n_episodes: int
    scale: str
    seed: int
    image_size: tuple[int, int]
    fps: int
    use_videos: bool
    repo_id: str
    progress: bool
    env_options: dict
    keep_failed: bool
    command: str | None
    dart_noise: float = 0.0
    carry_clearance: float | None = None
    takeover: dict | None = None
    first_take: int = 0
    stop_take: int | None = None

    @property
    def noise(self):
        """The :class:`~uaf_mini.teleop.dart.ActionNoise` on the executed actions (``None``: none)."""
        from uaf_mini.teleop.dart import ActionNoise

        return ActionNoise(self.dart_noise) if self.dart_noise > 0 else None

    @property
    def style(self):
        """The :class:`~uaf_mini.teleop.operator.OperatorStyle` of the takes (``None``: the default)."""
        if self.carry_clearance is None:
            return None
        from uaf_mini.teleop.operator import OperatorStyle

        return OperatorStyle(carry_clearance=self.carry_clearance)

    @property
    def take_limit(self) -> int:
        """The take before which the recording stops."""
        if self.stop_take is not None:
            return self.stop_take
        return self.first_take + MAX_TAKES_PER_EPISODE * self.n_episodes


@dataclass(frozen=True)
class Takeover:
    """A DAgger round's recording: from episode ``from_episode`` on, a policy begins each take and the
    re-planning operator finishes it (:class:`uaf_mini.teleop.takeover.TakeoverAgent`); only the
    operator's part is recorded.

    Attributes:
        policy: Called with the recording's environment, returns the policy as an agent
            (``reset(seed)``, ``act(observation)``).
        from_episode: The first episode recorded as a takeover; the ones before are ordinary takes,
            the same as those of a recording without takeovers.
        identity: What identifies the policy (its checkpoint and a hash of its weights), JSON-able:
            a resume must match it.
    """

    policy: Callable
    from_episode: int
    identity: dict


def next_take(root: Path, seed: int, episodes: list[dict], first: int = 0) -> int:
    """The first take not yet decided (``first`` at least): after every saved episode and skipped take."""
    takes = [int(r["seed"]) - int(seed) * 100003 for r in episodes]
    takes += [int(r["take"]) for r in load_skipped_takes(root)]
    return max(takes, default=first - 1) + 1


def is_dataset(root: Path) -> bool:
    """Whether ``root`` holds a dataset (its ``meta/info.json``)."""
    return (root / "meta" / "info.json").is_file()


def saved_episodes(root: Path) -> int | None:
    """``total_episodes`` of ``info.json``, or ``None`` if it cannot be read."""
    try:
        return int(json.loads((root / "meta" / "info.json").read_text()).get("total_episodes", 0))
    except (OSError, ValueError):
        return None
