"""The pattern generator of method section 4 against a plain numpy computation."""
import math

import numpy as np
import pytest
import torch

from dynamics import PatternGenerator
from dynamics.cpg import NumpyPattern, TorchPattern
from evolution.trial.protocols import get_protocol


def expected(robot, gait, t, measured, frequency, rate_limit):
    phase, amplitude, offset = np.moveaxis(gait, -1, 0)
    theta = offset + amplitude * np.sin(2 * np.pi * frequency * np.reshape(t, (-1, 1)) + phase)
    theta = np.clip(theta, measured - rate_limit, measured + rate_limit)
    return np.clip(theta, robot.lower, robot.upper)


def inputs(robot, batch=256, seed=3):
    """Raw policy-like gait parameters, per-robot times, and measured positions around the
    range (a leg can be pushed a little past its limits)."""
    rng = np.random.default_rng(seed)
    middle, half = robot.middle_configuration(), (robot.upper - robot.lower) / 2
    gait = np.stack([rng.uniform(-np.pi, np.pi, (batch, robot.n_joints)),
                     rng.uniform(-1, 1, (batch, robot.n_joints)),
                     middle + rng.uniform(-1.5, 1.5, (batch, robot.n_joints)) * half], axis=-1)
    t = rng.uniform(0, 20, batch)
    measured = middle + rng.uniform(-1.1, 1.1, (batch, robot.n_joints)) * half
    return gait, t, measured


@pytest.mark.parametrize("frequency, rate_limit", [(0.5, math.radians(5)), (1.0, math.radians(5)), (0.7, 0.02)])
def test_targets_match_numpy(mantis, frequency, rate_limit):
    gait, t, measured = inputs(mantis)
    cpg = PatternGenerator(mantis, frequency=frequency, rate_limit=rate_limit)
    got = cpg(torch.as_tensor(gait), torch.as_tensor(t), torch.as_tensor(measured)).numpy()
    want = expected(mantis, gait, t, measured, frequency, rate_limit)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    # Every branch is exercised: free targets, rate-clamped ones, and limit-clamped ones.
    raw = expected(mantis, gait, t, measured, frequency, np.inf)
    rate_clamped = np.abs(raw - measured) > rate_limit
    at_limit = (want == mantis.lower) | (want == mantis.upper)
    assert (~rate_clamped & ~at_limit).any() and (rate_clamped & ~at_limit).any() and at_limit.any()


def test_scalar_time_and_frequency(mantis):
    gait, _, measured = inputs(mantis, batch=8)
    cpg = PatternGenerator(mantis, frequency=0.5, rate_limit=10.0)
    now = cpg(torch.as_tensor(gait), 3.25, torch.as_tensor(measured))
    np.testing.assert_allclose(now.numpy(), expected(mantis, gait, 3.25, measured, 0.5, 10.0), atol=1e-12)
    # One period (2 s at 0.5 Hz) later the targets repeat; half a period later they do not.
    later = cpg(torch.as_tensor(gait), 5.25, torch.as_tensor(measured))
    np.testing.assert_allclose(later.numpy(), now.numpy(), atol=1e-12)
    assert not torch.allclose(cpg(torch.as_tensor(gait), 4.25, torch.as_tensor(measured)), now)


def test_gradient_flows_where_unclamped(mantis):
    gait, t, measured = inputs(mantis, batch=32)
    gait = torch.as_tensor(gait).requires_grad_()
    target = PatternGenerator(mantis)(gait, torch.as_tensor(t), torch.as_tensor(measured))
    target.sum().backward()
    raw = expected(mantis, gait.detach().numpy(), t, measured, 0.5, np.inf)
    free = (np.abs(raw - measured) < math.radians(5)) & (raw > mantis.lower) & (raw < mantis.upper)
    np.testing.assert_array_equal(gait.grad[..., 2].numpy(), free.astype(float))   # d target / d offset


@pytest.mark.parametrize("kwargs", [{"frequency": 0.0}, {"frequency": -1.0}, {"frequency": math.nan},
                                    {"frequency": math.inf}, {"rate_limit": 0.0}, {"rate_limit": -0.1},
                                    {"rate_limit": math.nan}])
def test_bad_parameters_are_refused(mantis, kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs)).replace("_", " ")):
        PatternGenerator(mantis, **kwargs)


@pytest.mark.parametrize("shape", [(1, 17, 3), (1, 18, 2), (18,)])
def test_bad_gait_shape_is_refused(mantis, shape):
    cpg = PatternGenerator(mantis)
    with pytest.raises(ValueError, match="gait must have shape"):
        cpg(torch.zeros(shape, dtype=torch.float64), 0.0, torch.zeros(1, 18, dtype=torch.float64))


@pytest.mark.parametrize("which", ["gait", "time", "measured"])
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_input_is_refused(mantis, which, bad):
    gait, t, measured = (torch.as_tensor(a) for a in inputs(mantis, batch=4))
    {"gait": gait, "time": t, "measured": measured}[which].view(-1)[5 if which != "time" else 2] = bad
    cpg = PatternGenerator(mantis)
    with pytest.raises(ValueError, match="not finite"):
        cpg(gait, t, measured)
    cpg(gait, t, measured, check=False)   # unchecked: no error (and no host sync)


def test_the_numpy_face_is_the_torch_one(mantis):
    """NumpyPattern (the native backend's face, libm's sine) against PatternGenerator itself
    (TorchPattern's) on random gaits, with each clamp of both on both sides."""
    B = 64
    cpg = PatternGenerator(mantis, get_protocol("reference").frequency)
    numpy_face, torch_face = NumpyPattern(cpg), TorchPattern(cpg)
    rng = np.random.default_rng(5)
    lower, upper = np.asarray(mantis.lower), np.asarray(mantis.upper)
    worst, seen = 0.0, set()
    for t in (0.0, 0.032, 1.5, 7.3, 123.456):
        gait = np.stack([rng.uniform(-math.pi, math.pi, (B, mantis.n_joints)), rng.uniform(0, 1.5, (B, mantis.n_joints)),
                         rng.uniform(-1.5, 1.5, (B, mantis.n_joints))], axis=-1)
        measured = rng.uniform(lower - 0.05, upper + 0.05, (B, mantis.n_joints))
        numpy_face.use(torch.from_numpy(gait))
        torch_face.use(torch.from_numpy(gait))
        fast = numpy_face(t, measured)
        exact = cpg(torch.from_numpy(gait), t, torch.from_numpy(measured)).numpy()
        assert np.array_equal(torch_face(t, torch.from_numpy(measured)).numpy(), exact)
        worst = max(worst, float(np.abs(fast - exact).max()))
        raw = cpg.raw(torch.from_numpy(gait), t).numpy()
        rate = cpg.rate_limit
        seen |= {"rate up" if (raw > measured + rate).any() else "", "rate down" if (raw < measured - rate).any() else "",
                 "upper" if (exact == upper).any() else "", "lower" if (exact == lower).any() else "",
                 "free" if (np.abs(exact - raw) == 0).any() else ""}
    assert seen >= {"rate up", "rate down", "upper", "lower", "free"}
    assert worst <= 4.5e-16, worst   # measured 2.2e-16: torch's sine and libm's differ in the last bit at most
