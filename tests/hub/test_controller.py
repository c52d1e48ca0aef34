from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from inhand.hub.manipulation.controller import Controller
from inhand.hub.manipulation.trajectories import TrajectoryError, from_csv, sinusoid, stepped


@given(st.integers(2, 80), st.integers(1, 10), st.floats(-100, 100), st.floats(-100, 100), st.data())
def test_controller_never_leaves_the_range(n, max_step, target, est, data) -> None:
    ctl = Controller(n, max_step)
    pos = data.draw(st.integers(0, n - 1))
    for _ in range(5):
        cmd = ctl.command(target, est, pos)
        assert abs(cmd) <= max_step
        pos += cmd
        assert 0 <= pos < n
        est = data.draw(st.floats(-100, 100))


def test_controller_moves_toward_target() -> None:
    ctl = Controller(40, 3)
    assert ctl.command(20, 10, 10) == 3
    assert ctl.command(9, 10, 10) == -1
    assert ctl.command(10.2, 10, 10) == 0
    assert ctl.command(100, 38, 38) == 1  # clamped at the end of the range
    with pytest.raises(ValueError, match="finite"):
        ctl.command(float("nan"), 0, 0)
    with pytest.raises(ValueError, match="outside"):
        ctl.command(1, 0, 40)


def test_stepped_is_seed_000s() -> None:
    t = stepped(0.0, 20.0, step=5.0, hold=2)
    assert list(t) == [10, 10, 15, 15, 10, 10, 5, 5, 10, 10, 15, 15, 10, 10]


def test_sinusoid_shape() -> None:
    t = sinusoid(-34.4, 32.3, moves=200)
    assert t.shape == (200,)
    assert t.min() >= -34.4 and t.max() <= 32.3
    c = (-34.4 + 32.3) / 2
    assert np.allclose(t - c, -(t[::-1] - c))  # symmetric in time: first/last 30 comparable
    assert np.ptp(t) > 0.8 * (32.3 + 34.4)  # uses most of the range


def test_from_csv(tmp_path) -> None:
    p = tmp_path / "t.csv"
    p.write_text("move,target\n0,1.5\n1,2.0\n")
    assert list(from_csv(p)) == [1.5, 2.0]
    p.write_text("move,target\n0,abc\n")
    with pytest.raises(TrajectoryError, match="line 2"):
        from_csv(p)
    p.write_text("move,target\n0,50\n")
    with pytest.raises(TrajectoryError, match="outside"):
        from_csv(p, lo=0, hi=20)
    with pytest.raises(TrajectoryError, match="not found"):
        from_csv(tmp_path / "none.csv")
    with pytest.raises(TrajectoryError, match="no column"):
        from_csv(p, column="x")
