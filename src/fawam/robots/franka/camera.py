"""Cameras for a real robot's observations: `CameraSource` and an OpenCV implementation.

    frame = camera.read()        # Frame(t_s, image [H, W, 3] uint8 RGB at the policy's size) or None
    camera.close()

The policy reads images at its checkpoint's size (fawam.policies.load.policy_image_size gives
(width, height)); every source resizes to it and stamps each frame with the robot's clock, so an
observation can say how old its pictures are. OpenCV (cv2) is imported only when an
`OpenCVCamera` is opened: it is no dependency of the project.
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
