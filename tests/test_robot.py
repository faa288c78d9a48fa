"""The robot description read from URDF: method section 1 for the Mantis, and the loader's refusals."""
import math
import sys

import numpy as np
import pytest
import torch

from dynamics import MANTIS_URDF, SimulationDiverged, Simulator, URDFError, load_robot

MOTORS = "RPC RPF RPT RMC RMF RMT RAC RAF RAT LPC LPF LPT LMC LMF LMT LAC LAF LAT".split()


def test_mantis_matches_spec(mantis):
    assert mantis.joint_names == tuple(MOTORS)
    assert mantis.leg_names == ("RP", "RM", "RA", "LP", "LM", "LA")
    assert mantis.legs == tuple(tuple(MOTORS[i:i + 3]) for i in range(0, 18, 3))
    limits = np.radians([[-15, 15], [40, 80], [-150, -105]] * 6)
    np.testing.assert_allclose(mantis.lower, limits[:, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(mantis.upper, limits[:, 1], rtol=0, atol=1e-9)
    assert mantis.mass == pytest.approx(236.0, abs=1e-9)
    coxa, femur, tibia = mantis.effort.reshape(6, 3).T
    assert np.all((1850 <= coxa) & (coxa <= 1950))
    assert np.all(femur == 3750) and np.all(tibia == 2050)
    np.testing.assert_array_equal(mantis.foot_radius, 0.15)


def test_solo12_loads_with_four_legs(solo12):
    assert solo12.n_legs == 4 and solo12.joints_per_leg == 3 and solo12.n_joints == 12
    assert solo12.leg_names == ("FL", "FR", "HL", "HR")


# --- bad input ---------------------------------------------------------------------------------

LEG = """
  <joint name="{name}" type="revolute">
    <parent link="base"/><child link="{name}_link"/>
    <axis xyz="0 0 1"/>{limit}
  </joint>
  <link name="{name}_link">
    <inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>
    {geometry}
  </link>"""
BASE = '<link name="base"><inertial><mass value="1"/>' \
       '<inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>'
LIMIT = '<limit lower="-1" upper="1" effort="10" velocity="10"/>'


def document(body: str, prolog: str = "") -> str:
    return f'<?xml version="1.0"?>\n{prolog}<robot name="r">{body}</robot>'


def test_missing_file_is_named(tmp_path):
    path = tmp_path / "nowhere.urdf"
    with pytest.raises(FileNotFoundError, match="not found") as err:
        load_robot(path)
    assert str(path) in str(err.value)


@pytest.mark.parametrize("text, problem", [
    ("solid leg\n  facet normal 0 0 1\n", "not well-formed XML"),
    (document(BASE), "no legs"),
    (document(BASE + LEG.format(name="leg", limit="", geometry="")), "'leg' has no position limits"),
], ids=["not-xml", "no-legs", "no-limits"])
def test_bad_urdf_names_file_and_problem(tmp_path, text, problem):
    path = tmp_path / "bad.urdf"
    path.write_text(text)
    with pytest.raises(URDFError, match=problem) as err:
        load_robot(path)
    assert str(path) in str(err.value)


MANTIS_TEXT = MANTIS_URDF.read_text()


@pytest.mark.parametrize("old, new, problem", [
    ('<parent link="RP_femur"/>', "", "joint 'RPT': has no <parent link=...>"),
    ('<child link="RP_femur"/>', "", "joint 'RPF': has no <child link=...>"),
    ('<sphere radius="0.15"/></geometry>\n    </collision>', '<sphere/></geometry>\n    </collision>',
     "<sphere>: attribute 'radius' is missing"),
    ('iyy="0.37875"', 'iyy="abc"', "link 'RP_\\w+' <inertial> <inertia>: iyy='abc' is not 1 number"),
    ('<mass value="2.0"/>', '<mass value="-2.0"/>', "link 'RP_femur' <inertial> <mass>: value=-2.0 is negative"),
    ('<mass value="2.0"/>', '<mass value="0"/>', "body of link 'RP_femur': mass 0.0 must be finite and > 0"),
    ('iyy="0.37875"', 'iyy="3.0"', "body of link 'RP_\\w+': principal moments .* triangle"),
    ('effort="3750"', 'effort="0"', "joint 'RPF' <limit>: effort='0' must be > 0"),
    ('xyz="0.3 0 0"', 'xyz="0.3 nan 0"', r"joint 'RPF' <origin>: xyz='0.3 nan 0' is not 3 number\(s\)"),
    ('<sphere radius="0.15"/></geometry>\n    </collision>', '<sphere radius="-0.15"/></geometry>\n    </collision>',
     "<sphere>: radius='-0.15' must be > 0"),
    ('lower="0.6981317008" upper="1.3962634016"', 'lower="1.3962634016" upper="0.6981317008"',
     "joint 'RPF' <limit>: lower=1.3962634016 is not below upper"),
], ids=["no-parent", "no-child", "no-radius", "not-a-number", "negative-mass", "zero-mass", "triangle",
        "zero-effort", "nan-origin", "negative-radius", "limits-swapped"])
def test_unphysical_or_broken_urdf_is_refused_per_problem(tmp_path, old, new, problem):
    assert old in MANTIS_TEXT
    path = tmp_path / "mutant.urdf"
    path.write_text(MANTIS_TEXT.replace(old, new, 1))
    with pytest.raises(URDFError, match=problem) as err:
        load_robot(path)
    assert str(err.value).startswith(str(path))


def test_size_limits_and_deep_chains(tmp_path, monkeypatch):
    chain = "".join(f'<link name="c{k}"/><joint name="j{k}" type="fixed"><parent link="{"c%d" % (k - 1) if k else "base"}"/>'
                    f'<child link="c{k}"/></joint>' for k in range(2400))
    path = tmp_path / "deep.urdf"
    path.write_text(document(BASE + LEG.format(name="leg", limit=LIMIT, geometry="") + chain))
    assert load_robot(path).joint_names == ("leg",)     # 2,400 levels: no recursion limit
    monkeypatch.setattr("dynamics.urdf.MAX_ELEMENTS", 1000)
    with pytest.raises(URDFError, match="above the limit of 1000"):
        load_robot(path)
    monkeypatch.setattr("dynamics.urdf.MAX_BYTES", 1000)
    with pytest.raises(URDFError, match="above the 1000-byte limit"):
        load_robot(path)


def test_pinocchio_refusal_is_captured(tmp_path, capfd):
    # A prismatic joint without limits passes our checks (it is no leg, so it is locked), but
    # urdfdom refuses it and explains why on stderr.
    path = tmp_path / "prismatic.urdf"
    foot = '<collision><geometry><sphere radius="0.1"/></geometry></collision>'
    slider = '<joint name="slide" type="prismatic"><parent link="base"/><child link="rail"/></joint><link name="rail"/>'
    path.write_text(document(BASE + LEG.format(name="leg", limit=LIMIT, geometry=foot) + slider))
    with pytest.raises(URDFError, match="Pinocchio cannot build a model.*slide.*PRISMATIC without limits") as err:
        load_robot(path)
    assert str(path) in str(err.value)
    assert capfd.readouterr().err == ""


def test_missing_meshes_are_not_needed(tmp_path):
    mesh = '<visual><geometry><mesh filename="package://gone/leg.stl"/></geometry></visual>' \
           '<collision><geometry><mesh filename="/gone/leg.stl"/></geometry></collision>'
    path = tmp_path / "meshes.urdf"
    path.write_text(document(BASE + LEG.format(name="leg", limit=LIMIT, geometry=mesh)))
    robot = load_robot(path)
    assert robot.joint_names == ("leg",)


def test_external_entities_are_not_resolved(tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("TOP-SECRET-4711")
    prolog = f'<!DOCTYPE robot [<!ENTITY x SYSTEM "file://{secret}">]>\n'
    path = tmp_path / "entity.urdf"
    path.write_text(document(BASE + "&x;" + LEG.format(name="leg", limit=LIMIT, geometry=""), prolog))
    opened, watching = [], [True]

    def audit(event, args):   # every open() from Python code (the XML parsers included)
        if watching and event == "open" and str(args[0]).endswith("secret.txt"):
            opened.append(args[0])

    sys.addaudithook(audit)   # cannot be removed again: it stops watching after this test
    try:
        with pytest.raises(URDFError, match="(?i)doctype|entit") as err:
            load_robot(path)
    finally:
        watching.clear()
    assert str(path) in str(err.value)
    assert "TOP-SECRET" not in str(err.value) and "TOP-SECRET" not in repr(err.value.__context__)
    assert opened == []


@pytest.fixture(scope="module")
def sim(mantis):
    return Simulator(mantis)


def test_nan_targets_are_rejected(sim, mantis):
    sim.reset()
    targets = torch.as_tensor(mantis.middle_configuration())[None].clone()
    targets[0, 4] = math.nan
    with pytest.raises(ValueError, match="NaN"):
        sim.step(targets)
    with pytest.raises(ValueError, match="NaN"):
        sim.apply_base_force([math.nan, 0.0, 0.0])
    assert sim.time == 0.0    # nothing was stepped


def test_runaway_force_is_detected(sim, mantis):
    sim.reset()
    sim.apply_base_force([1e9, 0.0, 0.0])    # 4e6 m/s^2: past the runaway speed in one substep
    with pytest.raises(SimulationDiverged, match="diverged"):
        sim.step(mantis.middle_configuration())


def test_nan_state_is_detected(sim, mantis):
    sim.reset()
    state = sim.state_dict()
    state["v"][0, 7] = math.nan
    sim.load_state_dict(state)
    with pytest.raises(SimulationDiverged, match="non-finite state"):
        sim.step(mantis.middle_configuration())



def test_reset_refuses_non_finite_or_misshapen_joints(sim, mantis):
    with pytest.raises(ValueError, match="18 finite angles"):
        sim.reset(joints=np.full(mantis.n_joints, np.nan))
    with pytest.raises(ValueError, match="18 finite angles"):
        sim.reset(joints=np.zeros(3))
    with pytest.raises(ValueError, match="height_offset"):
        sim.reset(height_offset=float("inf"))
