"""Camera images as LeRobot stores them: one MP4 per camera with the
episodes one after another (``videos/<key>/chunk-000/file-000.mp4``), AV1
(SVT-AV1) in yuv420p with LeRobot's encoder settings (GOP 2, CRF 30, preset
12), at the dataset's fps; each episode's span is its ``from_timestamp`` /
``to_timestamp`` in ``meta/episodes``. Encoded with PyAV."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ExportError

VIDEO_FILE = "videos/{key}/chunk-000/file-000.mp4"
CODEC, PIX_FMT = "libsvtav1", "yuv420p"
OPTIONS = {"g": "2", "crf": "30", "preset": "12"}


class VideoWriter:
    """Appends episodes' frames (k, H, W, 3) uint8 to one camera's MP4."""

    def __init__(self, root: Path, key: str, fps: int, height: int, width: int):
        try:
            import av
        except ImportError:
            raise ExportError("camera images need PyAV (pip install av), or export with --no-images") from None
        os.environ.setdefault("SVT_LOG", "1")            # SVT-AV1: errors only, not its banner on every file
        self.key, self.fps, self.height, self.width = key, fps, height, width
        self.rel = VIDEO_FILE.format(key=key)
        path = root / self.rel
        path.parent.mkdir(parents=True, exist_ok=True)
        self._container = av.open(str(path), "w")
        self._stream = self._container.add_stream(CODEC, rate=fps, options=dict(OPTIONS))
        self._stream.width, self._stream.height, self._stream.pix_fmt = width, height, PIX_FMT
        self._av = av
        self.frames = 0

    def append(self, frames: np.ndarray) -> tuple[float, float]:
        """Encode one episode's frames; returns its (from, to) timestamps (s)."""
        if frames.shape[1:] != (self.height, self.width, 3) or frames.dtype != np.uint8:
            raise ExportError(f"{self.key}: frames {frames.shape} {frames.dtype}, expected (k, {self.height}, "
                              f"{self.width}, 3) uint8")
        start = self.frames
        for img in frames:
            frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
            frame.pts = self.frames
            for packet in self._stream.encode(frame):
                self._container.mux(packet)
            self.frames += 1
        return start / self.fps, self.frames / self.fps

    def close(self) -> None:
        if self._container is None:
            return
        container, self._container = self._container, None
        for packet in self._stream.encode():
            container.mux(packet)
        container.close()

    def feature(self) -> dict[str, Any]:
        """The video feature's ``meta/info.json`` entry (LeRobot's layout)."""
        return {"dtype": "video", "shape": [self.height, self.width, 3], "names": ["height", "width", "channels"],
                "info": {"video.height": self.height, "video.width": self.width, "video.codec": "av1",
                         "video.pix_fmt": PIX_FMT, "video.is_depth_map": False, "video.fps": self.fps,
                         "video.channels": 3, "has_audio": False}}
