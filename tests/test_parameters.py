"""Parameter sets: Table I defaults and checked values."""

import dataclasses
import math

import numpy as np
import pytest

from controllers.parameters import MPCParameters, RateReading, VehicleLimits


def test_defaults_are_table_I_and_section_IV():
    p = MPCParameters()
    assert (p.w_x, p.w_y, p.w_z, p.w_u, p.w_ij) == (10, 10, 10, 1, 1000)
    assert (p.N_p, p.N_c, p.T_c, p.K_i, p.P_max, p.eps, p.D) == (3, 1, 0.2, 1, 5, 0.1, 2)
    assert (p.N_D, p.D_margin, p.right_hand) == (1, 0.0, 0.0)
    lim = VehicleLimits()
    np.testing.assert_allclose(lim.u_max, [2.5] * 3 + [0.075] * 3)
    np.testing.assert_allclose(lim.du_max(0.2), [0.25] * 3 + [0.005] * 3)


def test_per_second_reading_scales_with_T_c():
    lim = VehicleLimits(rate_reading=RateReading.PER_SECOND)
    np.testing.assert_allclose(lim.du_max(0.2), [0.05] * 3 + [0.001] * 3)


@pytest.mark.parametrize(
    "field,value",
    [
        ("w_x", -1.0),
        ("w_ij", math.nan),
        ("N_p", 0),
        ("N_p", 2.5),
        ("N_c", 4),
        ("T_c", 0.0),
        ("T_c", math.inf),
        ("P_max", 0),
        ("eps", 0.0),
        ("D", -2.0),
        ("w_i", 0.0),
        ("w_i", 1.5),
        ("N_D", 0),
        ("D_margin", -0.1),
        ("K_i", 0.05),
        ("N_p", True),
    ],
)
def test_bad_mpc_values_name_the_field_and_value(field, value):
    with pytest.raises(ValueError, match=f"MPCParameters.{field} .*{value!r}"):
        dataclasses.replace(MPCParameters(), **{field: value})


def test_right_hand_offset_cannot_exceed_the_margin():
    with pytest.raises(ValueError, match="right_hand must be <= D_margin"):
        MPCParameters(right_hand=0.5, D_margin=0.2)


@pytest.mark.parametrize(
    "field,value",
    [
        ("v_max", 0.0),
        ("omega_max", -1.0),
        ("dv_max", math.nan),
        ("domega_max", math.inf),
        ("rate_reading", "per-step"),
    ],
)
def test_bad_limits_name_the_field_and_value(field, value):
    with pytest.raises(ValueError, match=f"VehicleLimits.{field} .*{value!r}"):
        dataclasses.replace(VehicleLimits(), **{field: value})
