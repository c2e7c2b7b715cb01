"""Model files: the built-in arms are the papers' numbers, and bad files are refused clearly."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hydroarm import ModelError, load_robot
from hydroarm.model import MODELS_DIR

DEG = math.pi / 180


def test_hrm7_is_table1(hrm7):
    table1 = [  # q offset (deg), a (m), alpha (deg), d (m), range (deg)
        (-90, -0.055, -90, 1.015, (-45, 45)),
        (-90, 0.225, 90, 0.0, (-80, 42)),
        (0, 0.0, -90, 0.846, (-45, 45)),
        (-90, 0.360, 0, 0.0, (0, 124)),
        (0, 0.0, -90, 0.0, None),
        (90, 0.0, 90, 0.0, None),
        (0, 0.0, 0, 0.0, (-135, 135)),
    ]
    assert hrm7.convention == "standard" and hrm7.dof == 7
    for row, (off, a, alpha, d, _) in zip(hrm7.dh, table1, strict=True):
        assert np.allclose(row, [a, alpha * DEG, d, off * DEG], atol=1e-15)
    for lim, (*_, rng_deg) in zip(hrm7.joint_limits, table1, strict=True):
        if rng_deg is not None:
            assert np.allclose(lim, np.array(rng_deg) * DEG)
    assert np.allclose(hrm7.tool, np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.741],
                                            [0, 0, 0, 1]]))


def test_hydm6_is_table1(hydm6):
    assert hydm6.convention == "modified" and hydm6.dof == 6
    assert np.allclose(hydm6.dh[:, 1] / DEG, [0, 90, 0, 0, -90, -90])
    assert np.allclose(hydm6.joint_limits / DEG,
                       [[-90, 90], [0, 120], [-125, -5], [-50, 70], [-150, -30], [-180, 180]])
    reach = hydm6.dh[2, 0] + hydm6.dh[3, 0] + hydm6.dh[4, 0] + hydm6.dh[5, 2]
    assert 1.5 <= reach <= 2.0
    assert "ILLUSTRATIVE" in (MODELS_DIR / "hydm6.toml").read_text()


def test_load_by_path(tmp_path):
    p = tmp_path / "mine.toml"
    p.write_text((MODELS_DIR / "hydm6.toml").read_text().replace('id = "hydm6"', 'id = "mine"'))
    assert load_robot(p).id == "mine"
    assert load_robot(str(p)).dof == 6


def broken(tmp_path: Path, old: str, new: str) -> Path:
    text = (MODELS_DIR / "hrm7.toml").read_text()
    assert old in text
    p = tmp_path / "broken.toml"
    p.write_text(text.replace(old, new, 1))
    return p


@pytest.mark.parametrize("old, new, message", [
    ('convention = "standard"', 'convention = "sideways"', "convention"),
    ("a = -0.055", 'a = "x"', "finite number"),
    ("limits_deg = [-45, 45]", "limits_deg = [45, -45]", "lower < upper"),
    ("phi0_deg = 100", "phi0_deg = 150", "dead points"),
    ("stroke = 0.2197", "stroke = 0.1", "outside the cylinder"),
    ('kind = "rotary", name = "shoulder_yaw_rotary"', 'kind = "magic", name = "x"', "unknown"),
    ("alpha_deg = 90\nd = 0.0\noffset_deg = -90", "alpha_deg = 45\nd = 0.0\noffset_deg = -90",
     "elbow_height"),
    ("home_deg = 0\n", "home_deg = 90\n", "home_deg"),
    ("l0p = 0.343", "l0p = -1", "positive"),
])
def test_bad_model_files_are_refused(tmp_path, old, new, message):
    with pytest.raises(ModelError, match=message):
        load_robot(broken(tmp_path, old, new))


def test_unknown_model_name():
    with pytest.raises(ModelError, match="hrm7"):
        load_robot("nope")


def test_not_toml(tmp_path):
    p = tmp_path / "x.toml"
    p.write_text("this is = = not toml")
    with pytest.raises(ModelError, match="TOML"):
        load_robot(p)
