"""The masked dataset loader: :class:`MaskedDataset` and the frame decoding behind it.

A :class:`MaskedDataset` is the view of a master dataset that one sensor
configuration trains on (the masking itself is :mod:`uaf_mini.ablation.masking`). It
reads and decodes only the configuration's cameras, PNG images or video,
into an in-memory ``uint8`` cache, and returns batches in the form
``LeRobotDataset`` with ``delta_timestamps`` returns them (action chunks
with an ``action_is_pad`` mask).
"""

from __future__ import annotations

import io
import logging
import os
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch

from uaf_mini import layout
from uaf_mini.ablation.masking import (
    INDEX_COLUMNS,
    VIDEO_BACKEND,
    as_config,
    check_streams,
    mask_observation,
    masked_features,
    masked_stats,
    state_indices,
    state_names_of,
)
from uaf_mini.ablation.naming import SensorConfig

log = logging.getLogger(__name__)


def _decode_png_column(key: str, blobs: Sequence[bytes], threads: int = 2) -> np.ndarray:
    """Decode one camera's PNG bytes into a ``(N, H, W, 3)`` uint8 array.

    Kept as a module-level function so that tests can check which cameras
    get decoded.
    """
    from PIL import Image

    def one(b: bytes) -> np.ndarray:
        with Image.open(io.BytesIO(b)) as im:
            return np.asarray(im.convert("RGB"))

    if not blobs:
        return np.zeros((0, 0, 0, 3), np.uint8)
    with ThreadPoolExecutor(max_workers=max(1, threads)) as pool:
        return np.stack(list(pool.map(one, blobs, chunksize=64)))


def _decode_video_episode(key: str, path: Path, timestamps: list[float], tolerance_s: float) -> np.ndarray:
    """Decode the frames of one camera and episode from its video file (uint8 HWC)."""
    from lerobot.datasets.video_utils import decode_video_frames

    frames = decode_video_frames(path, timestamps, tolerance_s, VIDEO_BACKEND, return_uint8=True)
    return frames.permute(0, 2, 3, 1).contiguous().numpy()


def _available_memory() -> int | None:
    """Available physical memory in bytes (Linux/macOS), or ``None`` if unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - platform without sysconf
        return None


def human_bytes(n: float) -> str:
    """``n`` bytes as a short human-readable size (``12.3 MB``)."""
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} GB"  # pragma: no cover


# --------------------------------------------------------------- the view
class MaskedDataset(torch.utils.data.Dataset):
    """A masked view of a master LeRobotDataset for one sensor configuration.

    Items agree frame for frame with ``LeRobotDataset(root,
    delta_timestamps=...)[i]`` on the kept keys: images float32 CHW in
    ``[0, 1]``, the state sliced to the configuration, ``action`` of shape
    ``(chunk, 30)`` with ``action_is_pad``, the index columns and ``task``.
    Unselected cameras are never read from disk.

    Args:
        root: Root folder of the master dataset.
        cfg: Sensor configuration or policy name.
        delta_timestamps: ``{"action": [0, 1/fps, ...]}`` as for
            ``LeRobotDataset``; ``None`` returns single 30-D actions.
        episodes: Episodes to load (default: all).
        repo_id: Repository id for the metadata (default ``local/<folder>``).
        tolerance_s: Timestamp tolerance, as in ``LeRobotDataset``.
        decode_threads: Threads used to decode PNG frames into the cache.
        verbose: Print the cache size before filling it.
        image_size: ``(height, width)`` the policy sees; frames are
            area-resampled per batch by :func:`mask_observation` (``None``:
            native size). The cache always holds native frames.
        images: Load the camera frames (``False``: state and actions only,
            for training on cached image features, see :mod:`uaf_mini.learn.encoder`).

    Raises:
        FileNotFoundError: If ``root`` holds no LeRobotDataset.
        ValueError: If the dataset lacks a stream the configuration needs.
    """

    def __init__(
        self,
        root: str | Path,
        cfg: SensorConfig | str,
        delta_timestamps: Mapping[str, Sequence[float]] | None = None,
        episodes: Sequence[int] | None = None,
        repo_id: str | None = None,
        tolerance_s: float = 1e-4,
        decode_threads: int | None = None,
        verbose: bool = True,
        image_size: tuple[int, int] | None = None,
        images: bool = True,
    ) -> None:
        from lerobot.datasets import LeRobotDatasetMetadata
        from lerobot.datasets.feature_utils import check_delta_timestamps, get_delta_indices

        self.root = Path(root)
        if not (self.root / "meta" / "info.json").is_file():
            raise FileNotFoundError(f"no LeRobotDataset at {self.root} (meta/info.json is missing)")
        self.cfg = as_config(cfg)
        self.repo_id = repo_id or f"local/{self.root.name}"
        self.meta = LeRobotDatasetMetadata(self.repo_id, root=self.root)
        self.fps = int(self.meta.fps)
        self.tolerance_s = tolerance_s
        check_streams(self.cfg, self.meta.features, where=f"the dataset at {self.root}")
        self.source_state_names = state_names_of(self.meta.features)
        self._state_index = state_indices(self.cfg, self.source_state_names)
        self.image_size = tuple(image_size) if image_size is not None else None
        self.load_images = bool(images)
        self.features = masked_features(self.cfg, self.meta.features, self.image_size)
        self.stats = masked_stats(self.cfg, self.meta.stats, self.source_state_names)

        self.delta_timestamps = dict(delta_timestamps) if delta_timestamps else None
        self.delta_indices: dict[str, list[int]] | None = None
        if self.delta_timestamps:
            unknown = [k for k in self.delta_timestamps if k != layout.ACTION_KEY]
            if unknown:
                raise ValueError(
                    f"delta_timestamps are supported for '{layout.ACTION_KEY}' only, got {unknown}"
                )
            check_delta_timestamps(self.delta_timestamps, self.fps, tolerance_s)
            self.delta_indices = get_delta_indices(self.delta_timestamps, self.fps)

        n_ep = self.meta.total_episodes
        self.episodes = tuple(range(n_ep)) if episodes is None else tuple(sorted(int(e) for e in episodes))
        bad = [e for e in self.episodes if not 0 <= e < n_ep]
        if bad:
            raise ValueError(f"episodes {bad} are not in the dataset ({n_ep} episodes)")
        self._load(decode_threads or min(2, os.cpu_count() or 1), verbose)

    # ----------------------------------------------------------- loading
    def _load(self, threads: int, verbose: bool) -> None:
        import pyarrow as pa
        import pyarrow.compute as pc
        import pyarrow.parquet as pq

        paths = sorted((self.root / "data").glob("*/*.parquet"))  # same order as LeRobotDataset
        if not paths:
            raise FileNotFoundError(f"no parquet files under {self.root / 'data'}")
        loaded = self.cfg.image_keys if self.load_images else ()
        image_cols = [k for k in loaded if self.meta.features[k]["dtype"] == "image"]
        video_cols = [k for k in loaded if self.meta.features[k]["dtype"] == "video"]
        columns = [layout.STATE_KEY, layout.ACTION_KEY, *INDEX_COLUMNS, *image_cols]
        wanted = pa.array(self.episodes, pa.int64())
        tables = []
        for p in paths:
            t = pq.read_table(p, columns=columns)
            t = t.filter(pc.is_in(t["episode_index"], value_set=wanted))
            tables.append(t)
        table = pa.concat_tables(tables)
        self.n_frames = table.num_rows

        def col_np(name: str, dtype, table=table) -> np.ndarray:
            return table[name].to_numpy().astype(dtype)

        def col_2d(name: str, table=table) -> torch.Tensor:
            flat = table[name].combine_chunks().flatten().to_numpy(zero_copy_only=False)  # respects offsets
            return torch.from_numpy(np.asarray(flat, dtype=np.float32).reshape(self.n_frames, -1).copy())

        self._state_full = col_2d(layout.STATE_KEY)
        self._action = col_2d(layout.ACTION_KEY)
        self._timestamp = torch.from_numpy(col_np("timestamp", np.float32))
        self._frame_index = torch.from_numpy(col_np("frame_index", np.int64))
        self._episode_index = torch.from_numpy(col_np("episode_index", np.int64))
        self._index = torch.from_numpy(col_np("index", np.int64))
        self._task_index = torch.from_numpy(col_np("task_index", np.int64))

        # Episode bounds in absolute indices, and the row of every absolute index.
        eps = self.meta.episodes
        ep_from = np.asarray(eps["dataset_from_index"], dtype=np.int64)
        ep_to = np.asarray(eps["dataset_to_index"], dtype=np.int64)
        ep = self._episode_index.numpy()
        self._ep_from = torch.from_numpy(ep_from[ep])
        self._ep_to = torch.from_numpy(ep_to[ep])
        abs_idx = self._index.numpy()
        lo = int(abs_idx.min()) if len(abs_idx) else 0
        lut = np.full(int(abs_idx.max()) - lo + 1 if len(abs_idx) else 1, -1, dtype=np.int64)
        lut[abs_idx - lo] = np.arange(len(abs_idx))
        self._abs_lo, self._abs_lut = lo, torch.from_numpy(lut)

        self._check_cache_size(loaded, verbose)
        self._images: dict[str, torch.Tensor] = {}
        for key in image_cols:
            structs = table[key].combine_chunks()
            blobs = structs.field("bytes").to_pylist()
            self._images[key] = torch.from_numpy(_decode_png_column(key, blobs, threads))
            shape = tuple(self._images[key].shape[1:])
            if shape != tuple(self.meta.features[key]["shape"]):
                raise ValueError(
                    f"'{key}' frames have shape {shape}, features say {self.meta.features[key]['shape']}"
                )
        for key in video_cols:
            self._images[key] = torch.from_numpy(self._decode_video(key))
        del table, tables

    def _check_cache_size(self, loaded, verbose: bool) -> None:
        """Set :attr:`cache_bytes` of the uint8 image cache; refuse one that would not fit in memory."""
        h, w = None, None
        for key in self.cfg.image_keys:
            h, w = self.meta.features[key]["shape"][:2]
            break
        nbytes = self.n_frames * len(loaded) * h * w * 3 if loaded else 0
        self.cache_bytes = nbytes
        if verbose and loaded:
            logging.getLogger(__name__).info(
                f"[masking] {self.cfg}: caching {len(self.cfg.image_keys)} camera(s) "
                f"x {self.n_frames} frames "
                f"x {h}x{w}x3 uint8 = {human_bytes(nbytes)} in memory "
                f"(skipping {len(layout.CAMERAS) - len(self.cfg.image_keys)} masked camera(s))"
            )
        avail = _available_memory()
        if avail is not None and nbytes > 0.8 * avail:
            raise MemoryError(
                f"the uint8 cache of {self.cfg} needs {human_bytes(nbytes)}, but only {human_bytes(avail)} "
                "of memory is available; use fewer episodes (episodes=...) or a smaller image size"
            )

    def _decode_video(self, key: str) -> np.ndarray:
        h, w, c = self.meta.features[key]["shape"]
        out = np.empty((self.n_frames, h, w, c), dtype=np.uint8)
        ep = self._episode_index.numpy()
        ts = self._timestamp.numpy()
        for e in self.episodes:
            rows = np.nonzero(ep == e)[0]
            if len(rows) == 0:
                continue
            info = self.meta.episodes[e]
            shift = float(info[f"videos/{key}/from_timestamp"])
            path = self.root / self.meta.get_video_file_path(e, key)
            out[rows] = _decode_video_episode(
                key, path, [shift + float(t) for t in ts[rows]], self.tolerance_s
            )
        return out

    # ---------------------------------------------------------- access
    def __len__(self) -> int:
        return self.n_frames

    @property
    def chunk_size(self) -> int | None:
        """Length of the action chunks, or ``None`` without delta timestamps."""
        return len(self.delta_indices[layout.ACTION_KEY]) if self.delta_indices else None

    def rows_of_episodes(self, episodes: Sequence[int]) -> np.ndarray:
        """Return the row positions (into this view) of the given episodes."""
        mask = np.isin(self._episode_index.numpy(), np.asarray(list(episodes), dtype=np.int64))
        return np.nonzero(mask)[0]

    def get_batch(self, rows: Sequence[int] | np.ndarray | torch.Tensor) -> dict:
        """Return a collated batch for the given row positions.

        This is the fast path of the training loop: one vectorised gather from
        the cache followed by :func:`mask_observation`.
        """
        rows_t = torch.as_tensor(np.asarray(rows, dtype=np.int64))
        if self.load_images:
            obs = {k: v.index_select(0, rows_t) for k, v in self._images.items()}
            obs[layout.STATE_KEY] = self._state_full.index_select(0, rows_t)
            batch: dict = mask_observation(
                obs, self.cfg, self.source_state_names, self._state_index, self.image_size
            )
        else:  # state only: the image inputs come from a feature cache
            batch = {
                layout.STATE_KEY: self._state_full.index_select(0, rows_t).index_select(-1, self._state_index)
            }
        if self.delta_indices is None:
            batch[layout.ACTION_KEY] = self._action.index_select(0, rows_t)
        else:
            delta = torch.tensor(self.delta_indices[layout.ACTION_KEY], dtype=torch.long)
            absq = self._index[rows_t, None] + delta[None, :]
            start, end = self._ep_from[rows_t, None], self._ep_to[rows_t, None]
            pad = (absq < start) | (absq >= end)
            clamped = torch.maximum(start, torch.minimum(end - 1, absq))
            qrows = self._abs_lut[clamped - self._abs_lo]
            batch[layout.ACTION_KEY] = self._action[qrows]
            batch[f"{layout.ACTION_KEY}_is_pad"] = pad
        batch["timestamp"] = self._timestamp[rows_t]
        batch["frame_index"] = self._frame_index[rows_t]
        batch["episode_index"] = self._episode_index[rows_t]
        batch["index"] = self._index[rows_t]
        batch["task_index"] = self._task_index[rows_t]
        tasks = self.meta.tasks
        batch["task"] = [tasks.iloc[int(t)].name for t in batch["task_index"]]
        return batch

    def __getitem__(self, i: int) -> dict:
        if not -self.n_frames <= i < self.n_frames:
            raise IndexError(f"index {i} out of range for {self.n_frames} frames")
        batch = self.get_batch([i % self.n_frames])
        return {k: v[0] for k, v in batch.items()}

    def summary(self) -> dict:
        """Sizes of this view, for tables and logs."""
        return {
            "policy": str(self.cfg),
            "cameras": len(self.cfg.cameras),
            "state_dim": self.cfg.state_dim,
            "action_dim": layout.ACTION_DIM,
            "frames": self.n_frames,
            "episodes": len(self.episodes),
            "cache_bytes": self.cache_bytes,
        }
