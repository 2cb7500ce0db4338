"""The settings every task of the suite shares (saved with every episode): images, cameras,
time limit, the wrench history and filter, the failure timing, sensor noise and impedance gains."""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from fawam.sim.robot import ImpedanceGains
from fawam.sim.sensors import WrenchNoise
from fawam.suite import CAMERAS, DEFAULT_SUITE_VERSION, SUITE_VERSIONS, WRENCH_HZ


@dataclass(frozen=True)
class SimConfig:
    """Settings shared by every task. Saved with every episode."""

    # v1: the FR3 arm (fawam.sim.fr3), the default; v0: the floating tool (fawam.sim.robot).
    suite_version: str = DEFAULT_SUITE_VERSION
    image_width: int = 128
    image_height: int = 96
    cameras: tuple[str, ...] = CAMERAS
    render: bool = True
    perturbation: bool = False
    time_limit_s: float = 60.0
    wrench_history: int = 60               # 0.5 s at 120 Hz, the force encoder's window
    filter_cutoff_hz: float = 10.0
    lost_contact_s: float = 2.0
    # Collection: after success go on for the task's run_on_s (success latched; a failure rule then
    # only ends the run-on), so the data shows what follows success. Evaluation ends at success.
    run_on: bool = False
    noise: WrenchNoise = field(default_factory=WrenchNoise)
    gains: ImpedanceGains = field(default_factory=ImpedanceGains)

    def validate(self) -> None:
        if self.suite_version not in SUITE_VERSIONS:
            raise ValueError(f"suite_version={self.suite_version!r}; valid: {SUITE_VERSIONS}")
        if not (16 <= self.image_width <= 256 and 16 <= self.image_height <= 192):
            raise ValueError(f"image size {self.image_width}x{self.image_height} outside 16x16..256x192")
        unknown = [c for c in self.cameras if c not in CAMERAS]
        if unknown or len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"cameras {self.cameras} must be distinct names from {CAMERAS}")
        if not 1.0 <= self.time_limit_s <= 600.0:
            raise ValueError(f"time_limit_s={self.time_limit_s} outside [1, 600]")
        if self.wrench_history < 1:
            raise ValueError("wrench_history must be >= 1")
        if not 0 < self.filter_cutoff_hz < WRENCH_HZ / 2:
            raise ValueError(f"filter_cutoff_hz={self.filter_cutoff_hz} outside (0, {WRENCH_HZ / 2})")
        self.noise.validate()
        self.gains.validate()

    def to_dict(self) -> dict:
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.__dict__.copy() if hasattr(v, "__dataclass_fields__") else (list(v) if isinstance(v, tuple) else v)
        return out

    @classmethod
    def from_dict(cls, d: dict) -> "SimConfig":
        known = {f.name for f in fields(cls)}
        extra = set(d) - known
        if extra:
            raise ValueError(f"unknown SimConfig keys {sorted(extra)}; valid: {sorted(known)}")
        kw = dict(d)
        # A config saved before the suite had versions describes the floating tool.
        kw.setdefault("suite_version", "v0")
        if "noise" in kw:
            kw["noise"] = WrenchNoise(**kw["noise"])
        if "gains" in kw:
            kw["gains"] = ImpedanceGains(**kw["gains"])
        if "cameras" in kw:
            kw["cameras"] = tuple(kw["cameras"])
        return cls(**kw)
