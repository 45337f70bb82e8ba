"""studies/twin_run.py's per-tick power and energy, against hand-derived values (the real run's record is
checked in the browser against MuJoCo's measured energy: tests/api/test_ui_page.py, marked slow)."""

from __future__ import annotations

import numpy as np
import pytest

from studies.twin_run import energy_so_far, tick_power


def test_tick_power_is_the_exact_power_of_each_ticks_torques():
    # tick 0: [1*3]+ + [(-2)(1)]+ = 3 W out, 0.1 (1 + 2) + 0.5 (1 + 4) = 2.8 W lost; tick 1: at rest, 0.1 + 0.5 lost
    p = tick_power(np.array([[1.0, -2.0], [0.0, 1.0]]), np.array([[3.0, 1.0], [0.0, 0.0]]),
                   np.array([0.1, 0.1]), np.array([0.5, 0.5]))
    assert p == pytest.approx([5.8, 0.6])


def test_energy_so_far_holds_each_ticks_power_over_its_period():
    assert energy_so_far(np.array([1.0, 2.0, 3.0]), 0.1) == pytest.approx([0.0, 0.1, 0.3])
