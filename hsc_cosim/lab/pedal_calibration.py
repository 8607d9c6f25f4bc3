"""A pedal calibration: each pedal's rest and full-travel readings (``hsc-cosim
pedal-check``), applied to the live readings and kept as a small JSON file beside the
participant's runs.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields

from hsc_cosim.lab.wire import is_number


@dataclass(frozen=True)
class PedalCalibration:
    """Rest and full-travel readings of each pedal (``hsc-cosim pedal-check``).

    A live reading ``r`` becomes ``(r - rest) / (full - rest)``, clipped to [0, 1]: game
    pedals rest above 0 or never reach 1, and some read backwards (full below rest).
    """

    accelerator_rest: float = 0.0
    accelerator_full: float = 1.0
    brake_rest: float = 0.0
    brake_full: float = 1.0

    def __post_init__(self) -> None:
        for name in ("accelerator", "brake"):
            rest, full = getattr(self, f"{name}_rest"), getattr(self, f"{name}_full")
            if not (0.0 <= rest <= 1.0 and 0.0 <= full <= 1.0) or abs(full - rest) < 0.05:
                raise ValueError(
                    f"{name}: rest {rest:g} and full {full:g} must lie in [0, 1] "
                    "(the readings are fractions) at least 0.05 apart"
                )

    def apply(self, accelerator: float, brake: float) -> tuple[float, float]:
        def one(r: float, rest: float, full: float) -> float:
            return min(max((r - rest) / (full - rest), 0.0), 1.0)

        return (
            one(accelerator, self.accelerator_rest, self.accelerator_full),
            one(brake, self.brake_rest, self.brake_full),
        )

    @classmethod
    def load(cls, path) -> PedalCalibration:
        """Read a calibration file; ``ValueError`` (one line) if it is not one."""
        from pathlib import Path

        keys = [f.name for f in fields(cls)]
        try:
            if Path(path).is_dir() or Path(path).stat().st_size > 65536:
                raise ValueError("a directory or larger than 64 KiB")
            obj = json.loads(Path(path).read_text(encoding="utf-8"))
            if not isinstance(obj, dict):
                raise ValueError("not a JSON object")
            missing = [k for k in keys if k not in obj]
            if missing:
                raise ValueError(f"no {missing[0]}")
            bad = [k for k in keys if not is_number(obj[k])]
            if bad:
                raise ValueError(f"{bad[0]} is {str(obj[bad[0]])[:20]!r}, not a finite number")
            return cls(**{k: float(obj[k]) for k in keys})
        except (OSError, ValueError, RecursionError) as err:
            reason = getattr(err, "strerror", None) or str(err).splitlines()[0]
            raise ValueError(f"{path}: not a pedal calibration ({reason})") from None

    def save(self, path, source: str) -> None:
        from pathlib import Path

        from hsc_cosim.storage.atomic import write_json

        write_json({"version": 1, "source": source, **asdict(self)}, Path(path))
