"""The calibrated model: a least-squares line per motor and direction from tendon change (mm) to the
measured joint angle (deg), with R^2, residual standard error and 95 % confidence and prediction bands, and
its file (TOML)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import tomli_w

from ..errors import ConfigError
from ..files import Fields, read_toml, write_text_atomic
from .model import DIRECTIONS, check_direction, check_motor

ArrayLike = npt.ArrayLike

_CALIBRATION_FORMAT = "jointvision.calibrated_model"
_CALIBRATION_VERSION = 1


@dataclass(frozen=True)
class LinearFit:
    """Ordinary least-squares line y = slope * x + intercept with its 95 % bands.

    ``residual_se`` = sqrt(SSE / (n - 2)); ``x_mean`` and ``sxx`` = sum((x - x_mean)^2) of the fitted data;
    ``t975`` = Student-t 0.975 quantile with n - 2 degrees of freedom.
    """

    slope: float
    intercept: float
    r2: float
    residual_se: float
    n: int
    x_mean: float
    sxx: float
    t975: float
    x_name: str = "dl_mm"
    y_name: str = "angle_deg"

    @property
    def slope_se(self) -> float:
        """Standard error of the slope, residual_se / sqrt(sxx)."""
        return self.residual_se / math.sqrt(self.sxx)

    @property
    def intercept_se(self) -> float:
        """Standard error of the intercept, residual_se * sqrt(1/n + x_mean^2 / sxx)."""
        return self.residual_se * math.sqrt(1.0 / self.n + self.x_mean**2 / self.sxx)

    def predict(self, x: ArrayLike) -> np.ndarray:
        """Fitted y at ``x``."""
        return self.slope * np.asarray(x, dtype=float) + self.intercept

    def _half_width(self, x: ArrayLike, extra: float) -> np.ndarray:
        xa = np.asarray(x, dtype=float)
        return self.t975 * self.residual_se * np.sqrt(extra + 1.0 / self.n + (xa - self.x_mean) ** 2 / self.sxx)

    def confidence_band(self, x: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) 95 % confidence band of the mean line at ``x``."""
        y, h = self.predict(x), self._half_width(x, 0.0)
        return y - h, y + h

    def prediction_band(self, x: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) 95 % prediction band of a new observation at ``x``."""
        y, h = self.predict(x), self._half_width(x, 1.0)
        return y - h, y + h

    def inverse(self, y: ArrayLike) -> np.ndarray:
        """x at which the fitted line takes the value ``y``."""
        if self.slope == 0.0:
            raise ConfigError(f"cannot invert the fit of {self.y_name} on {self.x_name}: slope is 0")
        return (np.asarray(y, dtype=float) - self.intercept) / self.slope


def fit_line(x: ArrayLike, y: ArrayLike, x_name: str = "dl_mm", y_name: str = "angle_deg") -> LinearFit:
    """Least-squares fit of y on x. ValueError if n < 3, the lengths differ, values are not finite or x is constant."""
    from scipy import stats

    xa = np.asarray(x, dtype=float).ravel()
    ya = np.asarray(y, dtype=float).ravel()
    if xa.size != ya.size:
        raise ConfigError(f"{x_name} and {y_name} must have the same length, got {xa.size} and {ya.size}")
    n = int(xa.size)
    if n < 3:
        raise ConfigError(f"need at least 3 points to fit {y_name} on {x_name} with error estimates, got {n}")
    if not (np.all(np.isfinite(xa)) and np.all(np.isfinite(ya))):
        raise ConfigError(f"{x_name} and {y_name} must be finite")
    x_mean = float(np.mean(xa))
    dx = xa - x_mean
    sxx = float(np.dot(dx, dx))
    if sxx <= 0.0 or np.ptp(xa) == 0.0:
        raise ConfigError(f"{x_name} is constant ({xa[0]:.9g}); the slope is undetermined")
    y_mean = float(np.mean(ya))
    dy = ya - y_mean
    slope = float(np.dot(dx, dy) / sxx)
    intercept = y_mean - slope * x_mean
    resid = ya - (slope * xa + intercept)
    sse = float(np.dot(resid, resid))
    sst = float(np.dot(dy, dy))
    r2 = 1.0 - sse / sst if sst > 0.0 else 1.0
    return LinearFit(
        slope=slope,
        intercept=intercept,
        r2=r2,
        residual_se=math.sqrt(sse / (n - 2)),
        n=n,
        x_mean=x_mean,
        sxx=sxx,
        t975=float(stats.t.ppf(0.975, n - 2)),
        x_name=str(x_name),
        y_name=str(y_name),
    )


@dataclass(frozen=True)
class CalibratedModel:
    """Fitted lines per (motor, direction), e.g. ``(1, "out")``, mapping dL (mm) to the measured joint angle (deg).

    dL is one signed quantity in every regime: the pulling motor's tendon change ``r (servo - taut)``
    (``Servo.pulled_mm``, the protocol's ``dl_mm``): >= 0 for 'out' (its tendon pulled in past taut), <= 0 for
    'back' (its tendon still paid out). It is not the magnitude the geometric model's g is written in (for
    'back' that is ``-dL``). The angle is the signed joint angle the fit was made to.
    """

    fits: dict[tuple[int, str], LinearFit] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for key, fit in self.fits.items():
            if not (isinstance(key, tuple) and len(key) == 2):
                raise ConfigError(f"fit keys must be (motor, direction) tuples, got {key!r}")
            check_motor(key[0])
            check_direction(key[1])
            if not isinstance(fit, LinearFit):
                raise ConfigError(f"fit for {key!r} must be a LinearFit, got {type(fit).__name__}")

    def fit(self, motor: int, direction: str) -> LinearFit:
        """The fit for ``(motor, direction)``; ValueError if there is none."""
        key = (check_motor(motor), check_direction(direction))
        try:
            return self.fits[key]
        except KeyError:
            raise ConfigError(
                f"no calibration for motor {motor}, direction {direction!r}; have {sorted(self.fits)}"
            ) from None

    def angle_deg(self, motor: int, dl_mm: float, direction: str) -> float:
        """Calibrated joint angle (deg) for tendon change ``dl_mm`` (mm)."""
        return float(self.fit(motor, direction).predict(dl_mm))

    def dl_mm(self, motor: int, angle_deg: float, direction: str) -> float:
        """Signed tendon change dL = r (servo - taut) of the pulling motor (mm) the calibration predicts for
        ``angle_deg`` (deg); ``Servo.servo_for_pulled_deg(dL)`` is its servo command."""
        return float(self.fit(motor, direction).inverse(angle_deg))


_FIT_FLOAT_FIELDS = ("slope", "intercept", "r2", "residual_se", "x_mean", "sxx", "t975")


def save_calibrated(model: CalibratedModel, path: str | Path) -> None:
    """Write ``model`` to a TOML file, atomically."""
    entries: list[dict[str, Any]] = []
    for (motor, direction), fit in sorted(model.fits.items()):
        entry: dict[str, Any] = {"motor": int(motor), "direction": str(direction)}
        entry.update({name: float(getattr(fit, name)) for name in _FIT_FLOAT_FIELDS})
        entry.update({"n": int(fit.n), "x_name": fit.x_name, "y_name": fit.y_name})
        entries.append(entry)
    doc = {"format": _CALIBRATION_FORMAT, "version": _CALIBRATION_VERSION, "fit": entries}
    write_text_atomic(path, tomli_w.dumps(doc))


def load_calibrated(path: str | Path) -> CalibratedModel:
    """Read a model written by :func:`save_calibrated`; every field is checked (ConfigError naming it)."""
    f = Fields(read_toml(path, "calibrated model"), path)
    if f.data.get("format") != _CALIBRATION_FORMAT:
        raise ConfigError(f"{f.name('format')} must be {_CALIBRATION_FORMAT!r}, got {f.data.get('format')!r}")
    if f.data.get("version") != _CALIBRATION_VERSION:
        raise ConfigError(f"{path}: unsupported 'version' {f.data.get('version')!r} (expected {_CALIBRATION_VERSION})")
    fits: dict[tuple[int, str], LinearFit] = {}
    for entry in f.tables("fit"):
        motor = entry.integer("motor", lo=1, hi=2)
        direction = entry.string("direction", choices=DIRECTIONS)
        values = {name: entry.number(name) for name in _FIT_FLOAT_FIELDS}
        if not values["sxx"] > 0.0:
            raise ConfigError(f"{entry.name('sxx')} must be positive, got {values['sxx']!r}")
        if values["residual_se"] < 0.0 or values["t975"] <= 0.0:
            raise ConfigError(f"{entry.name('residual_se')} and 't975' must be positive")
        key = (motor, direction)
        if key in fits:
            raise ConfigError(f"{path}: duplicate calibration for motor {motor}, direction {direction!r}")
        fits[key] = LinearFit(n=entry.integer("n", lo=3), x_name=entry.string("x_name", "dl_mm"),
                              y_name=entry.string("y_name", "angle_deg"), **values)
    return CalibratedModel(fits=fits)
