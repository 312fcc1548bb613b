import math

import numpy as np
import pytest

from jointvision.devices.ndi import AuroraTracker, FakeTracker, record_em
from jointvision.errors import DeviceError
from jointvision.validation.em import em_joint_angles, read_em_csv


class Clock:
    def __init__(self):
        self.t = 0.0

    def now(self):
        return self.t

    def sleep(self, dt):
        self.t += max(dt, 1e-3)


def test_record_and_read_back(tmp_path):
    clock = Clock()

    def angle(t):
        return 0.0 if t < 0.5 else 30 * math.sin(t)

    n = record_em(FakeTracker(angle, now=clock.now), tmp_path / "em.csv", 2.0, now=clock.now, sleep=clock.sleep)
    assert 75 <= n <= 81
    rec = read_em_csv(tmp_path / "em.csv")
    em = em_joint_angles(rec, "1", "2", axis=np.array([0.0, 1.0, 0.0]), zero_mask=rec.t_s < 0.4)
    truth = np.array([angle(t) for t in rec.t_s])
    assert np.nanmax(np.abs(em.angle_deg - truth)) < 2.0  # sampled a moment before the row's time stamp


def test_unplugged_keeps_rows(tmp_path):
    clock = Clock()
    with pytest.raises(DeviceError, match="unplugged"):
        record_em(FakeTracker(lambda t: 0.0, now=clock.now, fail_after=10), tmp_path / "em.csv", 5.0,
                  now=clock.now, sleep=clock.sleep)
    assert len((tmp_path / "em.csv").read_text().splitlines()) == 1 + 2 * 10


def test_aurora_without_library_or_device():
    with pytest.raises(DeviceError):
        AuroraTracker("/dev/null-not-a-port")
