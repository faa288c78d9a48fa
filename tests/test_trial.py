"""The trial loop: determinism, batch independence, kill-and-resume, progress, validation."""
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from evolution.trial.logs import read_log
from evolution.trial.run import LoopObserver, TrialConfig, run_trial, run_trials

ROOT = Path(__file__).resolve().parents[1]
# The default 16 ms substeps (the native backend is stable there; the retired numpy one was not).
TINY = dict(population=6, generations=3, checkpoint_every=1)


def _log(d: Path) -> bytes:
    return (d / "log.csv").read_bytes()


@pytest.fixture(scope="module")
def alone(tmp_path_factory):
    out = tmp_path_factory.mktemp("alone")
    dirs = [out / f"t{k}" for k in range(2)]
    for k, d in enumerate(dirs):
        run_trial(TrialConfig.of(trial=k, **TINY), d)
    return dirs


def test_log_format_and_seeds(alone, tmp_path):
    log = read_log(alone[0] / "log.csv")
    assert (log["Generation"] == 0).sum() == 6 and len(log) == 6 + 2 * 3
    assert sorted(log["Individual"][:6]) == list(range(1, 7))
    again = tmp_path / "again"
    run_trial(TrialConfig.of(trial=0, **TINY), again)
    assert _log(again) == _log(alone[0])          # same seed: byte-identical
    assert _log(alone[1]) != _log(alone[0])       # another trial index: another stream


def test_the_first_evaluation_walks_the_first_genome_from_the_standing_start(alone):
    """The robot is never reset, but a trial's first evaluation starts from the standing start:
    its DistanceDifference is how far evolution.replay walks the GA's first genome (drawn from
    the trial's own stream) in one evaluation window, so the window, the genome it ran and the
    distance's definition are the trial loop's own. Its stability ratios are the support test's:
    no constant (measured on these 12 evaluations: 0.23 to 0.99)."""
    import json
    from evolution.replay.walk import replay
    from evolution.optimizers.ssga import SSGA

    config = TrialConfig.of(trial=0, **TINY)
    log = read_log(alone[0] / "log.csv")
    genes = json.loads((alone[0] / "manifest.json").read_text())["genome_size"]
    first = SSGA(genes, config.ga.population, config.ga.tournament, config.ga.mutation_rate, config.ga.mutation_scale,
                 seeds=[config.streams()[0]]).ask()[0].numpy()
    walked = replay(config, first, seconds=470 * 0.032)["distance"]
    assert log["Individual"][0] == 1 and log["DistanceDifference"][0] == pytest.approx(walked, rel=1e-12, abs=0)
    assert len(np.unique(log["StabilityRatio"])) > 1 and 0 < log["StabilityRatio"].min() < log["StabilityRatio"].max() < 1


class _Counter(LoopObserver):
    def __init__(self):
        self.calls, self.loops = {}, []

    def timed(self, stage, fn):
        def counted(*args, **kwargs):
            self.calls[stage] = self.calls.get(stage, 0) + 1
            return fn(*args, **kwargs)
        return counted

    def loop_done(self, wall, cpu):
        self.loops.append((wall, cpu))


def test_an_observer_sees_every_stage_and_changes_nothing(alone, tmp_path):
    observer = _Counter()
    started = time.perf_counter()
    [result] = run_trials([TrialConfig.of(trial=0, **TINY)], [tmp_path / "observed"], observer=observer)
    elapsed = time.perf_counter() - started
    frames = (6 + 2 * 3) * 470                        # reference protocol: 470 frames per evaluation
    subepisodes = -(-frames // 98)                    # the policy runs once per 98-frame sub-episode
    assert observer.calls["physics"] == frames
    assert observer.calls["policy"] == subepisodes
    assert observer.calls["cpg"] == frames - subepisodes   # a sub-episode's first frame holds its targets
    assert observer.calls["stability"] == frames + 6 + 2 * 3   # each frame's inputs, each evaluation's test
    # The observer gets the frame loop's own seconds, the ones the result reports, within the call's.
    [(wall, cpu)] = observer.loops
    assert result["wall_seconds"] == wall <= elapsed
    assert result["cpu_seconds_per_evaluation"] == pytest.approx(cpu / (6 + 2 * 3), rel=1e-12)
    assert _log(tmp_path / "observed") == _log(alone[0])


def test_batch_of_eight_matches_alone(alone, tmp_path):
    dirs = [tmp_path / f"b{k}" for k in range(8)]
    results = run_trials([TrialConfig.of(trial=k, **TINY) for k in range(8)], dirs)
    assert _log(dirs[0]) == _log(alone[0]) and _log(dirs[1]) == _log(alone[1])
    assert (dirs[0] / "best.npz").read_bytes() == (alone[0] / "best.npz").read_bytes()
    assert len({_log(d) for d in dirs}) == 8 and {r["batch"] for r in results} == {8}


def test_batch_resumes_trials_checkpointed_at_different_frames(alone, tmp_path):
    # A batch killed while writing its checkpoints leaves trials a checkpoint apart: they
    # resume in groups by frame and end as if run alone.
    class Stop(Exception):
        pass

    def stop_at(n):
        calls = []

        def progress(_):
            calls.append(1)
            if len(calls) == n:
                raise Stop
        return progress

    dirs = [tmp_path / f"b{k}" for k in range(2)]
    for k, stop in ((0, 9), (1, 11)):   # checkpoints after 8 and after 10 evaluations
        with pytest.raises(Stop):
            run_trial(TrialConfig.of(trial=k, **TINY), dirs[k], progress=stop_at(stop))
    run_trials([TrialConfig.of(trial=k, **TINY) for k in range(2)], dirs)
    assert _log(dirs[0]) == _log(alone[0]) and _log(dirs[1]) == _log(alone[1])


def test_progress_and_finished_trials_are_not_rerun(alone):
    calls = []
    result = run_trial(TrialConfig.of(trial=0, **TINY), alone[0], progress=calls.append)
    assert calls == [] and result["evaluations"] == 6 + 2 * 3   # finished: read back, not rerun


@pytest.mark.slow
def test_killed_trial_resumes_to_identical_logs(tmp_path):
    whole = tmp_path / "whole"
    run_trial(TrialConfig.of(**{**TINY, "generations": 40}), whole)
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "evolution.trial", "--population", "6", "--generations", "40",
           "--checkpoint-every", "1", "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=ROOT)
    deadline = time.time() + 60
    while time.time() < deadline and not (out / "checkpoint.pt").exists():
        time.sleep(0.05)
    time.sleep(np.random.default_rng().uniform(0.0, 0.8))  # a random moment after a checkpoint
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (out / "result.json").exists(), "the trial finished before it could be killed"
    subprocess.run(cmd + ["--resume"], cwd=ROOT, check=True, capture_output=True)
    assert _log(out) == _log(whole)


def test_evolution_improves_on_the_initial_population(tmp_path):
    """In every one of four trials (study seeds 0 to 3, one lockstep batch), the last 20 children
    walk 1.5 times farther on average than the 10 random genomes they started from: selection works. The
    robot is never reset, so an evaluation also depends on the state the previous one left and
    a single best is noisy; a mean of 20 is not. Measured over seeds 0 to 5: 1.9 to 8 times the
    initial mean (0.32 -> 2.56 m for seed 0)."""
    dirs = [tmp_path / f"s{k}" for k in range(4)]
    run_trials([TrialConfig.of(population=10, generations=30, seed=k, checkpoint_every=100) for k in range(4)], dirs)
    for d in dirs:
        log = read_log(d / "log.csv")
        distance, children = log["DistanceDifference"], log["Generation"] > 0
        assert distance[children][-20:].mean() > 1.5 * distance[~children].mean(), d.name


@pytest.mark.parametrize("change, message", [
    (dict(arm="scope-7x9"), "scope-7x9"),
    (dict(arm="scope-6x8"), "dense"),
    (dict(arm="bogus"), "unknown arm"),
    (dict(population=4), "population=4"),
    (dict(mutation_rate=-0.1), "mutation_rate"),
    (dict(generations=-1), "generations"),
    (dict(protocol="fast"), "protocol"),
])
def test_bad_configuration_is_refused_before_running(change, message, tmp_path):
    with pytest.raises(ValueError, match=message):
        run_trial(TrialConfig.of(**{**TINY, **change}), tmp_path / "never")
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize("backend", ["native", "torch"])
def test_a_foot_is_down_when_it_touches_not_when_it_pushes(backend, tmp_path):
    """The support test's feet are the authors' TouchSensors, of Webots' default type "bumper": a
    foot in the ground counts with no force on it, a foot in the air not even with one."""
    import torch
    from evolution.trial.loop import Batch

    batch = Batch.build([TrialConfig.of(population=5, generations=0, backend=backend)], [tmp_path / "t"], resume=False)
    sim, F = batch.sim, batch.evaluation.n_feet
    for _ in range(30):            # settle on the ground under the robot's weight
        sim.step(batch.robot.stance)
    state = sim.state
    heights = np.asarray(sim.foot_positions()[0, :, 2]) - sim.contact_points().radius[:F]
    assert (heights < 0).all()     # standing: every foot sphere is in the ground
    zero = state.last_force * 0
    lifted = state.q.clone() if isinstance(state.q, torch.Tensor) else state.q.copy()
    lifted[:, 2] += 1.0
    for q, force, down in ((state.q, zero, True), (lifted, zero + 1e3, False)):
        sim.state = state.replace(q=q, last_force=force)
        batch.evaluation.frames = 0
        batch.evaluation.record()
        assert (np.asarray(batch.evaluation.down[0]) == down).all()


@pytest.mark.parametrize("finished", [False, True])
def test_a_resume_refuses_a_trial_run_on_other_physics(finished, tmp_path):
    """The settings' text can stay while its numbers move (contact "" is the robot's default set):
    the manifest and result record the parameters the simulator ran, and a resume compares them."""
    import json
    from evolution.trial.run import TrialError
    config = TrialConfig.of(**{**TINY, "generations": 1 if finished else 3})
    d = tmp_path / "t"
    run_trial(config, d)
    if not finished:
        (d / "result.json").unlink()       # as if killed after its first checkpoint
    name = "result.json" if finished else "manifest.json"
    saved = json.loads((d / name).read_text())
    assert saved["physics"]["contact"]["stiffness"] == 6.25e5     # the Mantis runs the Webots sets
    saved["physics"]["contact"]["stiffness"] = 2e5
    (d / name).write_text(json.dumps(saved))
    with pytest.raises(TrialError, match=r"contact stiffness 200000.0 \(saved\) != 625000.0 \(now\)"):
        run_trial(config, d)
    saved["physics"]["contact"]["stiffness"] = 6.25e5    # the same numbers, an older solve
    from dynamics.state import SOLVER_REVISION
    saved["physics"]["solver"]["revision"] = SOLVER_REVISION - 1
    (d / name).write_text(json.dumps(saved))
    with pytest.raises(TrialError, match=rf"solver revision {SOLVER_REVISION - 1} \(saved\) != {SOLVER_REVISION} \(now\)"):
        run_trial(config, d)
    del saved["physics"]
    (d / name).write_text(json.dumps(saved))
    with pytest.raises(TrialError, match="before trials recorded their physics"):
        run_trial(config, d)
