"""Cameras for a real robot's observations: `CameraSource`, an OpenCV and a RealSense implementation.

    frame = camera.read()        # Frame(t_s, image [H, W, 3] uint8 RGB at the policy's size) or None
    camera.close()

The policy reads images at its checkpoint's size (fawam.policies.load.policy_image_size gives
(width, height)); every source resizes to it and stamps each frame with the robot's clock, so an
observation can say how old its pictures are. OpenCV (cv2) is imported only when an
`OpenCVCamera` is opened, pyrealsense2 only when a `RealSenseCamera` is: neither is a dependency
of the project. `--camera NAME=DEVICE` opens an OpenCV device (an index, URL or video file);
`--camera NAME=realsense:SERIAL` a RealSense (`realsense:` alone: the first one found).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class Frame:
    t_s: float            # robot clock when the frame was grabbed
    image: np.ndarray     # [H, W, 3] uint8, RGB


@runtime_checkable
class CameraSource(Protocol):
    name: str             # the camera's name in the observation ("wrist", "front", "top": fawam.suite.CAMERAS)

    def read(self) -> Frame | None:
        ...

    def close(self) -> None:
        ...


def _import_cv2():
    try:
        import cv2
    except ImportError as e:
        raise ImportError("OpenCVCamera needs OpenCV: pip install opencv-python-headless "
                          f"(import cv2 failed: {e})") from e
    return cv2


class OpenCVCamera:
    """A `cv2.VideoCapture` device (index or URL), frames resized to `size` = (width, height)."""

    def __init__(self, name: str, device: int | str, size: tuple[int, int],
                 clock: Callable[[], float] = time.monotonic, capture=None):
        w, h = (int(v) for v in size)
        if w < 1 or h < 1:
            raise ValueError(f"camera {name!r}: image size must be positive (width, height), got {size!r}")
        self.name, self.size, self.clock = name, (w, h), clock
        self._cv2 = _import_cv2()
        self._cap = capture if capture is not None else self._cv2.VideoCapture(device)
        if not self._cap.isOpened():
            raise RuntimeError(f"camera {name!r}: cv2.VideoCapture({device!r}) did not open")

    def read(self) -> Frame | None:
        ok, bgr = self._cap.read()
        t = self.clock()
        if not ok or bgr is None:
            return None
        cv2 = self._cv2
        if (bgr.shape[1], bgr.shape[0]) != self.size:
            bgr = cv2.resize(bgr, self.size, interpolation=cv2.INTER_AREA)
        return Frame(t, np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dtype=np.uint8))

    def close(self) -> None:
        self._cap.release()


def _resize_rgb(rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """[H, W, 3] uint8 -> [h, w, 3] for size (w, h): Pillow's box filter (area averaging), as
    OpenCVCamera's INTER_AREA; Pillow comes with matplotlib."""
    if (rgb.shape[1], rgb.shape[0]) == tuple(size):
        return rgb
    from PIL import Image

    return np.asarray(Image.fromarray(np.ascontiguousarray(rgb, dtype=np.uint8)).resize(size, Image.Resampling.BOX))


class RealSenseCamera:
    """An Intel RealSense colour stream (pyrealsense2), RGB frames resized to `size` = (width, height).

    The stream runs at `stream_size` (a mode the camera offers; 640 x 480 by default) and 30 fps;
    `read` waits at most `timeout_ms` for a frame and returns None when none came."""

    def __init__(self, name: str, serial: str | None, size: tuple[int, int], stream_size: tuple[int, int] = (640, 480),
                 timeout_ms: int = 100, clock: Callable[[], float] = time.monotonic, rs=None):
        w, h = (int(v) for v in size)
        if w < 1 or h < 1:
            raise ValueError(f"camera {name!r}: image size must be positive (width, height), got {size!r}")
        if rs is None:
            try:
                import pyrealsense2 as rs
            except ImportError as e:
                raise ImportError("RealSenseCamera needs pyrealsense2: pip install pyrealsense2 "
                                  f"(import failed: {e})") from e
        self.name, self.size, self.clock, self.timeout_ms = name, (w, h), clock, int(timeout_ms)
        self._pipe, config = rs.pipeline(), rs.config()
        if serial:
            config.enable_device(serial)
        config.enable_stream(rs.stream.color, int(stream_size[0]), int(stream_size[1]), rs.format.rgb8, 30)
        try:
            self._pipe.start(config)
        except RuntimeError as e:
            raise RuntimeError(f"camera {name!r}: RealSense {serial or '(first found)'} did not start: {e}") from e

    def read(self) -> Frame | None:
        ok, frames = self._pipe.try_wait_for_frames(self.timeout_ms)
        t = self.clock()
        color = frames.get_color_frame() if ok else None
        if not color:
            return None
        rgb = np.asanyarray(color.get_data())
        return Frame(t, np.ascontiguousarray(_resize_rgb(rgb, self.size), dtype=np.uint8))

    def close(self) -> None:
        self._pipe.stop()


def open_camera(name: str, device: str, size: tuple[int, int]) -> CameraSource:
    """`--camera NAME=DEVICE`: `realsense:[SERIAL]` a RealSense, a number an OpenCV index, else an
    OpenCV URL or file."""
    if device.startswith("realsense:"):
        return RealSenseCamera(name, device.partition(":")[2] or None, size)
    return OpenCVCamera(name, int(device) if device.isdigit() else device, size)
