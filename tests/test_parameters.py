"""Contact and servo parameters named in text (dynamics.parameters), and a trial that uses them."""
import pytest

from benchmarks.validation.fidelity import VARIANTS
from dynamics import ContactParams, ServoParams
from dynamics.parameters import contact_params, servo_params
from evolution.trial.logs import read_log
from evolution.trial.run import TrialConfig, run_trial


def test_the_texts_name_the_sets_and_their_changes(mantis):
    assert contact_params(mantis, "", 3.0) == ContactParams.webots(friction=3.0)     # the Mantis's default set
    assert servo_params(mantis, "") == ServoParams.webots()
    assert contact_params(mantis, "project", 3.0) == ContactParams.for_robot(mantis, friction=3.0)
    assert servo_params(mantis, "project") == ServoParams.for_robot(mantis)
    assert contact_params(mantis, "webots", 12.0) == ContactParams.webots()
    assert servo_params(mantis, "webots") == ServoParams.webots()
    assert contact_params(mantis, "webots, whole_body=false", 12.0) == ContactParams.webots(whole_body=False)
    changed = servo_params(mantis, "velocity_gain=2e4,max_velocity=5")
    assert (changed.velocity_gain, changed.max_velocity) == (2e4, 5.0)
    assert changed.velocity_gain != ServoParams.webots().velocity_gain
    assert servo_params(mantis, "project,max_velocity=5") == ServoParams.for_robot(mantis, max_velocity=5.0)


@pytest.mark.parametrize("text, message", [
    ("stiffnes=1", "unknown field 'stiffnes'"),
    ("stiffness=soft", "stiffness='soft' is not a number"),
    ("friction=3", "friction is the trial's own setting"),
    ("whole_body=maybe", "whole_body='maybe' is not true or false"),
    ("damping=1,webots", "'webots' is not NAME=VALUE"),
    ("stiffness=-1", "stiffness"),
])
def test_bad_texts_are_refused_naming_the_part(mantis, text, message):
    with pytest.raises(ValueError, match=message):
        contact_params(mantis, text, 12.0)
    with pytest.raises(ValueError, match=f"trial config: .*{message}"):
        TrialConfig.of(contact=text, generations=0, population=5).validate()


def test_fidelity_variants_are_trial_settings(mantis):
    """Each variant's texts give back its parameters exactly (the fidelity study runs trials with them)."""
    for variant in VARIANTS.values():
        contact, servo = variant.texts()
        assert contact_params(mantis, contact, variant.contact.friction) == variant.contact
        assert servo_params(mantis, servo) == variant.servo


def test_a_trial_runs_with_the_contact_it_names(tmp_path):
    base = dict(generations=0, population=5, checkpoint_every=1)
    run_trial(TrialConfig.of(**base), tmp_path / "default")
    run_trial(TrialConfig.of(contact="", **base), tmp_path / "same")
    run_trial(TrialConfig.of(contact="stiffness=5e4", **base), tmp_path / "soft")
    default, same, soft = (read_log(tmp_path / d / "log.csv")["DistanceDifference"] for d in ("default", "same", "soft"))
    assert list(same) == list(default) and list(soft) != list(default)
