"""Tests of :class:`BipedParams`: the paper's Fig. 1 values, validation and leg helpers."""

import dataclasses
import math
import re

import pytest

from asym_biped_env.params import BipedParams

# Paper Fig. 1 (also tests/data/published_values.json), typed here on purpose.
FIG1 = {
    "L1": 0.275, "L2": 0.275, "L3": 0.05, "L4": 0.274, "L5": 0.274, "W": 0.15,
    "m1": 0.875, "m2": 0.875, "m3": 5.5, "m4": 0.85, "m5": 0.85, "g": 9.81,
}
FIELDS = list(FIG1)
# Left leg <-> right leg: shin L1/m1 <-> L5/m5, thigh L2/m2 <-> L4/m4.
LEG_SWAP = {"L1": "L5", "L5": "L1", "L2": "L4", "L4": "L2",
            "m1": "m5", "m5": "m1", "m2": "m4", "m4": "m2"}
# A robot with every field different, so that a swapped pair cannot hide.
DISTINCT = {
    "L1": 0.31, "L2": 0.27, "L3": 0.07, "L4": 0.25, "L5": 0.22, "W": 0.17,
    "m1": 0.9, "m2": 1.3, "m3": 4.1, "m4": 1.1, "m5": 0.7, "g": 9.7,
}


def test_fields_are_exactly_the_fig1_set():
    assert [f.name for f in dataclasses.fields(BipedParams)] == FIELDS


@pytest.mark.parametrize("name", FIELDS, ids=FIELDS)
def test_default_equals_fig1(name):
    value = getattr(BipedParams(), name)
    assert isinstance(value, float)
    assert value == FIG1[name]


def test_total_mass_is_the_sum_of_the_five_links():
    assert BipedParams().total_mass == pytest.approx(0.875 + 0.875 + 5.5 + 0.85 + 0.85, abs=1e-15)
    assert BipedParams(**DISTINCT).total_mass == pytest.approx(0.9 + 1.3 + 4.1 + 1.1 + 0.7, abs=1e-15)


@pytest.mark.parametrize("name", FIELDS, ids=FIELDS)
def test_frozen(name):
    p = BipedParams()
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(p, name, 1.0)
    assert getattr(p, name) == FIG1[name]


BAD_VALUES = [math.nan, math.inf, -math.inf, 0.0, -0.1, -1]
BAD_IDS = ["nan", "inf", "-inf", "zero", "negative", "negative-int"]


@pytest.mark.parametrize("bad", BAD_VALUES, ids=BAD_IDS)
@pytest.mark.parametrize("name", FIELDS, ids=FIELDS)
def test_rejects_non_finite_or_non_positive(name, bad):
    with pytest.raises(ValueError, match=rf"\b{re.escape(name)}\b"):
        BipedParams(**{name: bad})


@pytest.mark.parametrize("name", FIELDS, ids=FIELDS)
def test_rejects_non_numbers_naming_the_field(name):
    with pytest.raises(ValueError, match=rf"\b{re.escape(name)}\b"):
        BipedParams(**{name: "0.3"})


def test_accepts_ints_and_stores_floats():
    p = BipedParams(m3=5)
    assert p.m3 == 5.0 and isinstance(p.m3, float)


@pytest.mark.parametrize("base", [None, DISTINCT], ids=["fig1", "distinct"])
def test_symmetric_makes_both_legs_the_mean(base):
    src = FIG1 if base is None else base
    p = BipedParams.symmetric() if base is None else BipedParams.symmetric(BipedParams(**base))
    shin = (src["L1"] + src["L5"]) / 2
    thigh = (src["L2"] + src["L4"]) / 2
    m_shin = (src["m1"] + src["m5"]) / 2
    m_thigh = (src["m2"] + src["m4"]) / 2
    assert p.L1 == pytest.approx(shin, abs=1e-15) and p.L5 == pytest.approx(shin, abs=1e-15)
    assert p.L2 == pytest.approx(thigh, abs=1e-15) and p.L4 == pytest.approx(thigh, abs=1e-15)
    assert p.m1 == pytest.approx(m_shin, abs=1e-15) and p.m5 == pytest.approx(m_shin, abs=1e-15)
    assert p.m2 == pytest.approx(m_thigh, abs=1e-15) and p.m4 == pytest.approx(m_thigh, abs=1e-15)
    for name in ("L3", "W", "m3", "g"):
        assert getattr(p, name) == src[name]
    # The total mass is unchanged by averaging.
    assert p.total_mass == pytest.approx(sum(src[k] for k in ("m1", "m2", "m3", "m4", "m5")), abs=1e-14)
    # A symmetric robot is its own mirror image.
    assert p.mirrored() == p


@pytest.mark.parametrize("base", [FIG1, DISTINCT], ids=["fig1", "distinct"])
def test_mirrored_swaps_legs(base):
    p = BipedParams(**base)
    mirror = p.mirrored()
    for name in FIELDS:
        assert getattr(mirror, name) == base[LEG_SWAP.get(name, name)], name
    assert mirror.mirrored() == p
    assert p.mirrored() != p  # both bases are asymmetric


@pytest.mark.parametrize("base", [FIG1, DISTINCT], ids=["fig1", "distinct"])
def test_dict_round_trip(base):
    p = BipedParams(**base)
    d = p.to_dict()
    assert d == base
    assert list(d) == FIELDS
    assert BipedParams.from_dict(d) == p
    # to_dict returns a copy: editing it does not touch the parameters.
    d["m3"] = 1.0
    assert p.m3 == base["m3"]


def test_from_dict_partial_uses_defaults():
    p = BipedParams.from_dict({"m3": 6.0})
    assert p.m3 == 6.0
    assert p.L1 == FIG1["L1"]


def test_from_dict_rejects_unknown_keys():
    with pytest.raises(ValueError, match="hip_width"):
        BipedParams.from_dict({"L1": 0.3, "hip_width": 0.2})


def test_from_dict_validates_values():
    with pytest.raises(ValueError, match=r"\bW\b"):
        BipedParams.from_dict({"W": -0.15})
