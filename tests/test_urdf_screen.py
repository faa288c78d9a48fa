"""The URDF screen (dynamics/urdf.py) reads a file one way, the way Pinocchio does, and
refuses in time what would hang, crash or be read another way by Pinocchio."""
from __future__ import annotations

import os
import time

import numpy as np
import pytest

from dynamics import MANTIS_URDF, URDFError, load_robot
from dynamics.urdf import MAX_ATTRIBUTES, NUMBER

MANTIS_TEXT = MANTIS_URDF.read_text()
FEMUR_MASS = '<mass value="2.0"/>'   # RP_femur's
FEMUR_ORIGIN = '<origin xyz="0.3 0 0" rpy="0 0 0"/>'   # joint RPF's


def _mutant(tmp_path, old, new, encoding="utf-8"):
    assert old in MANTIS_TEXT
    path = tmp_path / "mutant.urdf"
    path.write_bytes(MANTIS_TEXT.replace(old, new, 1).encode(encoding))
    return path


@pytest.mark.parametrize("value", [" 1 ", "1 ", " 1", "\u0661", "\u0663.\u0665", "\uff11", "1_0", "0x10", "inf",
                                   "nan", "+nan", "1,5", "1d2", "", "\t1"])
def test_a_number_of_another_grammar_is_refused_not_read_differently(tmp_path, value):
    """float() takes ' 1 ' and an Arabic-Indic digit; urdfdom drops them (and the link's mass)."""
    path = _mutant(tmp_path, FEMUR_MASS, f'<mass value="{value}"/>')
    with pytest.raises(URDFError, match=r"link 'RP_femur' <inertial> <mass>: value=.* is not 1 number\(s\)"):
        load_robot(path)


@pytest.mark.parametrize("text, value", [("1", 1.0), ("+1", 1.0), ("1.", 1.0), (".5", 0.5), ("1e1", 10.0),
                                         ("2.5E-1", 0.25), ("007", 7.0)])
def test_every_form_of_the_grammar_gives_pinocchio_the_same_mass(tmp_path, text, value):
    assert NUMBER.fullmatch(text)
    robot = load_robot(_mutant(tmp_path, FEMUR_MASS, f'<mass value="{text}"/>'))
    assert robot.mass == pytest.approx(load_robot().mass - 2.0 + value, rel=1e-12)


@pytest.mark.parametrize("xyz", ["0 0 -9e8", "1e8 0 0", "0 101 0"])
def test_a_joint_origin_beyond_any_robot_is_refused(tmp_path, xyz):
    """On c0bdcbe 0 0 -9e8 and 1e8 0 0 ended in numpy's LinAlgError (a singular stance solve)."""
    with pytest.raises(URDFError, match=r"joint 'RPF' <origin>: xyz=.* out of range \(\|x\| > 100\)"):
        load_robot(_mutant(tmp_path, FEMUR_ORIGIN, f'<origin xyz="{xyz}" rpy="0 0 0"/>'))


def test_a_joint_origin_at_the_bound_loads(tmp_path):
    robot = load_robot(_mutant(tmp_path, FEMUR_ORIGIN, '<origin xyz="100 0 0" rpy="0 0 0"/>'))
    assert np.all(np.isfinite(robot.stance))


@pytest.mark.parametrize("old, new, problem", [
    (FEMUR_MASS, '<mass value="9.9e8"/>', r"<mass>: value='9.9e8' is out of range \(\|x\| > 10000\)"),
    ('iyy="0.37875"', 'iyy="2e5"', r"<inertia>: iyy='2e5' is out of range"),
    ('<sphere radius="0.15"/></geometry>\n    </collision>', '<sphere radius="1e3"/></geometry>\n    </collision>',
     r"<collision> 0 <sphere>: radius='1e3' is out of range"),
    ('rpy="0 0 0"/>', 'rpy="0 0 1e9"/>', r"<origin>: rpy='0 0 1e9' is out of range \(\|x\| > 100\)"),
    ('effort="3750"', 'effort="1e12"', r"<limit>: effort='1e12' is out of range"),
], ids=["mass", "inertia", "radius", "rpy", "effort"])
def test_every_magnitude_has_a_bound(tmp_path, old, new, problem):
    """A link of 9.9e8 kg loaded on c0bdcbe and the robot diverged within 0.1 s."""
    with pytest.raises(URDFError, match=problem):
        load_robot(_mutant(tmp_path, old, new))


def test_a_latin1_file_is_refused_at_the_byte(tmp_path):
    """On c0bdcbe a latin-1 link name loaded (expat honoured the declaration, Pinocchio read the
    bytes as UTF-8) and the Simulator then failed on the name."""
    text = MANTIS_TEXT.replace("RP_femur", "RP_f\u00e9mur")
    path = tmp_path / "latin1.urdf"
    path.write_bytes(('<?xml version="1.0" encoding="ISO-8859-1"?>\n' + text).encode("latin-1"))
    offset = path.read_bytes().index(b"\xe9")
    with pytest.raises(URDFError, match=f"not UTF-8 text \\(byte {offset} is 0xe9\\)"):
        load_robot(path)


def test_a_declared_encoding_other_than_utf8_is_refused(tmp_path):
    path = tmp_path / "declared.urdf"
    path.write_text('<?xml version="1.0" encoding="ISO-8859-1"?>\n' + MANTIS_TEXT)
    with pytest.raises(URDFError, match="declares encoding 'ISO-8859-1'"):
        load_robot(path)


def test_a_utf8_name_reads_the_same_in_pinocchio(tmp_path):
    path = _mutant(tmp_path, '<?xml version="1.0"?>', '<?xml version="1.0" encoding="UTF-8"?>')
    path.write_text(path.read_text().replace("RPF", "RP\u00e9"))
    robot = load_robot(path)
    assert "RP\u00e9" in robot.joint_names and robot.model.getJointId("RP\u00e9") < robot.model.njoints


@pytest.mark.parametrize("name", ["", " RPF", "RPF ", "R&#10;PF", "R&#9;PF", "x" * 300])
def test_a_name_no_reader_keeps_as_written_is_refused(tmp_path, name):
    path = _mutant(tmp_path, '<joint name="RPF"', f'<joint name="{name}"')
    with pytest.raises(URDFError, match="has no name|must be 1 to 256 printable characters"):
        load_robot(path)


@pytest.mark.parametrize("separator", ["\n", "\t", "\r\n"])
def test_whitespace_folded_by_expat_reaches_pinocchio_as_the_screen_read_it(tmp_path, separator):
    """expat reads a literal newline or tab in an attribute as a space, tinyxml2 keeps it: a joint
    named 'R<newline>PF' was 'R PF' to the screen and unknown to Pinocchio (an IndexError on
    c0bdcbe); a list '0.3<tab>0 0' was three numbers to one and an error to the other."""
    path = _mutant(tmp_path, '<joint name="RPF"', f'<joint name="R{separator}PF"')
    path.write_text(path.read_text().replace('xyz="0.3 0 0"', f'xyz="0.3{separator}0 0"', 1), newline="")
    robot = load_robot(path)
    assert "R PF" in robot.joint_names and robot.model.getJointId("R PF") < robot.model.njoints
    mantis = load_robot().model
    assert robot.model.jointPlacements[robot.model.getJointId("R PF")] == mantis.jointPlacements[mantis.getJointId("RPF")]


def test_many_attributes_are_refused_before_pinocchio_sees_them(tmp_path):
    """600,000 attributes on one element (8 MB): tinyxml2's quadratic lookup spun for minutes."""
    attributes = " ".join(f'a{i}="1"' for i in range(600_000))
    path = _mutant(tmp_path, '<robot name="mantis">', f'<robot name="mantis" {attributes}>')
    start = time.perf_counter()
    with pytest.raises(URDFError, match=f"<robot> has 600001 attributes, above the limit of {MAX_ATTRIBUTES}"):
        load_robot(path)
    assert time.perf_counter() - start < 10


@pytest.mark.parametrize("extra, problem", [
    ("<a/>" * 60_000, "more than 50000 elements"),
    ("<a>" * 40 + "</a>" * 40, "nested more than 32 deep"),
    ("".join(f'<a {" ".join(f"b{k}={chr(34)}1{chr(34)}" for k in range(60))}/>' for _ in range(3500)),
     "more than 200000 attributes"),
], ids=["elements", "depth", "attributes"])
def test_the_xml_bounds(tmp_path, extra, problem):
    path = _mutant(tmp_path, "</robot>", extra + "</robot>")
    with pytest.raises(URDFError, match=problem):
        load_robot(path)


def test_a_fifo_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "robot.urdf"
    os.mkfifo(fifo)
    with pytest.raises(URDFError, match="not a regular file"):
        load_robot(fifo)
