"""The trial in parts (evolution.trial.config, directory, checkpoint, loop, evaluation): what the split
must keep. A killed batch resumes to the bytes of an uninterrupted one, a batch of two gives the
bytes of two trials alone, a trial directory of the earlier format (its protocol stored as
`preset`, no `optimizer`) still resumes and reads as finished, config.diff names exactly the
settings that differ, and the numpy fast paths equal the kernels they stand for."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from dynamics import MANTIS_URDF
from evolution.trial import checkpoint
from evolution.trial.config import DEFAULTS, OPTIONAL, STORED_KEYS, ConfigError, PhysicsConfig, TrialConfig, diff, robot_hash
from evolution.io.files import read_npz, read_torch
from evolution.trial.loop import Batch, LoopObserver
from evolution.trial.protocols import get_protocol
from evolution.trial.stability import inside_support
from evolution.trial.run import finished_result, run_trials

TIMING = ("wall_seconds", "seconds_per_evaluation", "cpu_seconds_per_evaluation")
# The smallest trial with a checkpoint: two initial individuals (checkpointed after them), one
# generation of two children.
SMALL = dict(population=2, tournament=2, generations=1, checkpoint_every=1, seed=4, sensor_noise=0.01,
             fitness="distance_x_stability")
FRAMES = get_protocol("reference").evaluation_frames


class Kill(LoopObserver):
    """Stops the loop (as a kill would) before physics frame n."""

    def __init__(self, n: int):
        self.n = n

    def timed(self, stage, fn):
        if stage != "physics":
            return fn

        def step(*args, **kwargs):
            self.n -= 1
            if self.n < 0:
                raise KeyboardInterrupt
            return fn(*args, **kwargs)
        return step


def _outputs(d: Path) -> dict:
    """Everything a finished trial leaves, its timing figures aside."""
    result = json.loads((d / "result.json").read_text())
    out = {"log": (d / "log.csv").read_bytes(), "result": {k: v for k, v in result.items() if k not in TIMING}}
    for name in ("best.npz", "best_evaluation.npz"):
        out[name] = {k: v.tobytes() for k, v in read_npz(d / name).items()}
    return out


def _old_format(d: Path) -> None:
    """Rewrite d's records as a trial directory of the earlier format: the protocol stored as
    `preset`, no `optimizer`, no `step_name`."""
    for name in ("manifest.json", "result.json"):
        if (d / name).exists():
            data = json.loads((d / name).read_text())
            data.pop("step_name", None)
            config = data["config"]
            data["config"] = {("preset" if k == "protocol" else k): v for k, v in config.items() if k != "optimizer"}
            (d / name).write_text(json.dumps(data))
    if (d / "checkpoint.pt").exists():   # the GA's numbers are 0-d tensors there, as they always were
        state = read_torch(d / "checkpoint.pt")
        assert state["ga.generation"].ndim == 0 and state["ga.mutation_rate"].dtype == torch.float64


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("parts")
    configs = [TrialConfig.of(trial=k, **SMALL) for k in range(2)]
    whole = [out / f"whole{k}" for k in range(2)]
    run_trials(configs, whole, record=True)
    killed = [out / f"killed{k}" for k in range(2)]
    with pytest.raises(KeyboardInterrupt):
        # after the checkpoint that ends the initial population, inside the next window
        run_trials(configs, killed, record=True, observer=Kill(2 * FRAMES + 100))
    assert all((d / "checkpoint.pt").exists() and not (d / "result.json").exists() for d in killed)
    old = [out / f"old{k}" for k in range(2)]
    for k, d in zip(killed, old):
        shutil.copytree(k, d)
        _old_format(d)
    run_trials(configs, killed, record=True)
    run_trials(configs, old, record=True)
    return {"configs": configs, "whole": whole, "killed": killed, "old": old}


def test_a_killed_batch_resumes_to_the_bytes_of_an_uninterrupted_one(runs):
    for whole, killed in zip(runs["whole"], runs["killed"]):
        assert _outputs(killed) == _outputs(whole)
        # the log's Generation is the SSGA's own generation, and the GA has no steps log
        assert json.loads((whole / "result.json").read_text())["step_name"] == "generation"
        assert not (whole / "steps.csv").exists() and not (killed / "steps.csv").exists()
    assert _outputs(runs["whole"][0])["log"] != _outputs(runs["whole"][1])["log"]


@pytest.mark.slow   # two more trials (test_trial's batch of eight holds the logs and best.npz by default)
def test_a_batch_of_two_gives_the_bytes_of_two_trials_alone(runs, tmp_path):
    for config, whole in zip(runs["configs"], runs["whole"]):
        alone = tmp_path / f"t{config.trial}"
        run_trials([config], [alone], record=True)
        a, b = _outputs(whole), _outputs(alone)
        assert a["result"].pop("batch") == 2 and b["result"].pop("batch") == 1
        assert a == b


def test_a_directory_of_the_earlier_format_resumes_and_reads_as_finished(runs):
    for config, whole, old in zip(runs["configs"], runs["whole"], runs["old"]):
        assert (old / "log.csv").read_bytes() == (whole / "log.csv").read_bytes()
        _old_format(old)                        # now a finished trial of the earlier format
        result = finished_result(config, old)   # read, not moved aside
        assert result is not None and result["final_best"] == json.loads((whole / "result.json").read_text())["final_best"]
        assert not (old / "corrupt-1").exists()


def test_diff_names_exactly_the_settings_that_differ(tmp_path):
    asked = TrialConfig.of(arm="first54", population=7, sensor_noise=0.02).to_dict()
    saved = TrialConfig.of(arm="scope-6x9", population=7, sensor_noise=0.0, generations=9).to_dict()
    assert set(diff(saved, asked)) == {"arm", "sensor_noise", "generations"}
    assert set(diff(saved, asked, free=("generations",))) == {"arm", "sensor_noise"}
    assert diff(saved, saved) == {}
    # The earlier format: `preset` for protocol, no optimizer (the SSGA ran), `pinocchio` for native.
    old = {("preset" if k == "protocol" else k): v for k, v in saved.items() if k != "optimizer"}
    old["backend"] = "pinocchio"
    assert diff(old, saved) == {}
    assert set(diff(old, {**saved, "protocol": "paper", "optimizer": "cmaes"})) == {"protocol", "optimizer"}
    with pytest.raises(ValueError, match="both 'preset' and 'protocol'"):
        diff({**old, "protocol": "paper"}, saved)
    # The robot by content where the saved run's hash is known: a moved copy matches, an edit not.
    robot = Path(saved["robot"])
    moved = tmp_path / "elsewhere" / robot.name
    moved.parent.mkdir()
    shutil.copy(robot, moved)
    sha = robot_hash(robot)
    assert diff(saved, {**saved, "robot": str(moved)}, robot_sha256=sha) == {}
    assert set(diff(saved, {**saved, "robot": str(moved)})) == {"robot"}          # by path: differs
    moved.write_bytes(moved.read_bytes() + b"\n<!-- edited -->\n")
    assert set(diff(saved, {**saved, "robot": str(moved)}, robot_sha256=sha)) == {"robot"}
    assert set(diff(saved, {**saved, "robot": [str(robot), str(moved)]}, robot_sha256=[sha, sha])) == {"robot"}


def test_diff_of_a_partial_rerun_takes_some_values_of_a_grid_axis():
    saved = {"sensor_noise": [0.0, 0.035], "generations": 200}
    assert diff(saved, {"sensor_noise": 0.035, "generations": 200}, partial=True) == {}
    assert diff(saved, {"sensor_noise": [0.035, 0.0]}, partial=True) == {}
    assert set(diff(saved, {"sensor_noise": [0.0, 0.02]}, partial=True)) == {"sensor_noise"}
    assert set(diff(saved, {"sensor_noise": 0.035})) == {"sensor_noise"}           # a whole rerun: the axis
    assert set(diff(saved, {"generations": [200]}, partial=True)) == {"generations"}  # a saved value is no axis


def test_stored_configurations_read_in_todays_names():
    old = TrialConfig.from_dict({"preset": "paper", "backend": "pinocchio", "population": 7})
    assert (old.protocol.name, old.physics.backend, old.ga.optimizer, old.ga.population) == ("paper", "native", "ssga", 7)
    with pytest.raises(ConfigError, match="backend='pinocchio' is now called 'native'"):
        TrialConfig.of(backend="pinocchio")
    with pytest.raises(ConfigError, match="optimizer='bogus' must be one of ssga"):
        TrialConfig.of(optimizer="bogus")


def test_the_config_tree_stores_flat_in_the_stored_order():
    """Each flat setting lands in the part that owns it, and the stored form is the flat dict of
    every setting in STORED_KEYS' order (so manifest.json, result.json and best.npz are the bytes
    they were before the tree), read back to an equal configuration."""
    settings = {"arm": "first54", "protocol": "paper", "substep": 0.008, "population": 7, "tournament": 3,
                "sensor_noise": 0.035, "optimizer": "cmaes", "contact": "webots", "checkpoint_every": 4}
    config = TrialConfig.of(**settings)
    assert (config.arm, config.checkpoint_every) == ("first54", 4)
    assert (config.physics.substep, config.physics.contact) == (0.008, "webots")
    assert (config.protocol.name, config.protocol.sensor_noise) == ("paper", 0.035)
    assert (config.ga.optimizer, config.ga.population, config.ga.tournament) == ("cmaes", 7, 3)
    stored = config.to_dict()
    # an OPTIONAL setting (damage) at its default is left out: the bytes of a trial without it
    assert tuple(stored) == tuple(k for k in STORED_KEYS if k not in OPTIONAL)
    assert stored == {k: v for k, v in {**DEFAULTS, **settings}.items() if k not in OPTIONAL}
    assert TrialConfig.from_dict(stored) == config and config.replace(arm="sum").to_dict() == {**stored, "arm": "sum"}
    assert STORED_KEYS[:8] == ("robot", "arm", "protocol", "generations", "population", "seed", "trial", "sensor_noise")
    with pytest.raises(ValueError, match="unknown keys \\['bogus'\\]"):
        TrialConfig.of(bogus=1)


@pytest.mark.parametrize("settings, field", [
    (dict(substep=0.007), "substep"), (dict(friction=-1.0), "friction"), (dict(protocol="fast"), "protocol"),
    (dict(fitness="speed"), "fitness"), (dict(population=3), "population"), (dict(generations=1.5), "generations"),
    (dict(mutation_rate=float("nan")), "mutation_rate"), (dict(trial=-1), "trial"), (dict(checkpoint_every=0), "checkpoint_every"),
])
def test_each_part_refuses_its_bad_fields_when_made(settings, field):
    with pytest.raises(ConfigError) as caught:
        TrialConfig.of(**settings)
    assert caught.value.field == field and field in str(caught.value)


def test_the_robot_checks_run_once_per_physics_arm_and_protocol(tmp_path, monkeypatch):
    """validate's robot checks are cached on success: another trial of the same physics, arm and
    protocol (another seed or index) loads nothing again; another arm, or a changed robot file,
    is checked anew, and a refusal is not cached."""
    loads = []
    load = PhysicsConfig.load_robot
    monkeypatch.setattr(PhysicsConfig, "load_robot", lambda self: loads.append(self.robot) or load(self))
    robot = tmp_path / "mantis.urdf"
    robot.write_bytes(MANTIS_URDF.read_bytes())
    for k in range(3):
        TrialConfig.of(robot=str(robot), trial=k, seed=k).validate()
    assert len(loads) == 1
    TrialConfig.of(robot=str(robot), arm="first54").validate()
    assert len(loads) == 2
    robot.write_text(MANTIS_URDF.read_text().replace('name="', 'name="x', 1))   # same robot, other bytes
    TrialConfig.of(robot=str(robot)).validate()
    assert len(loads) == 3
    with pytest.raises(ConfigError, match="unknown arm"):
        TrialConfig.of(robot=str(robot), arm="bogus").validate()
    with pytest.raises(ConfigError, match="unknown arm"):
        TrialConfig.of(robot=str(robot), arm="bogus").validate()


def test_the_checkpoint_gives_each_part_back_what_it_gave():
    fields = {k: torch.zeros(1) for k in checkpoint.FIELDS}
    parts = {"sim": {"q": torch.arange(3.0)[None], "time": torch.tensor(0.5)},
             "ga": {"population": np.arange(6.0).reshape(1, 2, 3), "generation": 3, "mutation_rate": 0.003,
                    "awaiting": True}}
    back_fields, back = checkpoint.unpack(checkpoint.pack(fields, parts))
    assert back_fields.keys() == fields.keys()
    assert torch.equal(back["sim"]["q"], parts["sim"]["q"]) and torch.equal(back["sim"]["time"], parts["sim"]["time"])
    ga = back["ga"]
    assert isinstance(ga["population"], np.ndarray) and np.array_equal(ga["population"], parts["ga"]["population"])
    assert (ga["generation"], ga["mutation_rate"], ga["awaiting"]) == (3, 0.003, True)
    assert type(ga["generation"]) is int and type(ga["awaiting"]) is bool
    with pytest.raises(ValueError, match="unknown parts"):
        checkpoint.pack(fields, {"viewer": {}})


def _edge_cases():
    """(point, feet, down) of the support test's edge cases, six feet each."""
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5], [0.5, 0.5]], float)
    line = np.array([[0, 0], [1, 0], [2, 0], [3, 0], [4, 0], [5, 0]], float)
    same = np.zeros((6, 2))
    on = np.ones(6, bool)
    three = np.array([1, 1, 1, 0, 0, 0], bool)
    two = np.array([1, 1, 0, 0, 0, 0], bool)
    cases = [([0.5, 0.5], square, on), ([1.0, 0.5], square, on), ([1.0 + 1e-10, 0.5], square, on),
             ([1.0 + 1e-6, 0.5], square, on), ([1.0, 1.0], square, on), ([0.0, 0.0], square, three),
             ([0.5, 0.25], square, three), ([0.2, 0.8], square, three), ([0.5, 0.5], square, two),
             ([2.0, 0.0], line, on), ([2.0, 1e-12], line, on), ([0.0, 0.0], same, on), ([1e-10, 0.0], same, on),
             ([0.5, 0.5], square, np.zeros(6, bool))]
    return (np.array([c[0] for c in cases], float), np.stack([c[1] for c in cases]), np.stack([c[2] for c in cases]))


def test_the_support_test_on_tensors_is_the_numpy_one():
    rng = np.random.default_rng(11)
    B = 4000
    feet = rng.normal(size=(B, 6, 2))
    feet[: B // 4, 3:] = feet[: B // 4, :3]                     # repeated feet
    feet[B // 4: B // 2, :, 1] = 2.0 * feet[B // 4: B // 2, :, 0]   # all on a line
    point = rng.normal(size=(B, 2)) * 0.7
    point[B // 2: B // 2 + 500] = feet[B // 2: B // 2 + 500, 0]     # on a foot
    down = rng.random((B, 6)) < 0.6
    cases = [(point, feet, down), _edge_cases()]
    for point, feet, down in cases:
        mine = inside_support(point, feet, down)
        theirs = inside_support(torch.from_numpy(point), torch.from_numpy(feet), torch.from_numpy(down), xp=torch)
        assert isinstance(theirs, torch.Tensor) and theirs.dtype == torch.bool
        assert np.array_equal(theirs.numpy(), mine)
        assert 0 < mine.mean() < 1
    edge = inside_support(*_edge_cases())
    assert edge.tolist() == [True, True, True, False, True, True, True, False, False, False, False, False, False, False]
    empty = inside_support(torch.zeros(3, 2), torch.zeros(3, 2, 2), torch.ones(3, 2, dtype=torch.bool), xp=torch)
    assert empty.tolist() == [False] * 3   # two feet: no triangle


def test_a_torch_batch_measures_an_evaluation_as_the_native_one(tmp_path):
    """A few frames of the frame loop's parts on the torch backend (CPU) and on the native one:
    the evaluation's stable frames, distance and falls agree."""
    figures, threads = {}, torch.get_num_threads()
    torch.set_num_threads(1)   # a study's worker's setting; several threads on a loaded machine crawl
    try:
        _measure_a_few_frames(figures, tmp_path)
    finally:
        torch.set_num_threads(threads)
    native, on_torch = figures["native"], figures["torch"]
    assert native[0].max() > 0                       # some frames stood above the support polygon
    assert np.array_equal(native[0], on_torch[0])     # stable frames
    assert np.allclose(native[1], on_torch[1], rtol=0, atol=1e-9) and native[1].min() > 0   # distance
    assert np.array_equal(native[4], on_torch[4])     # fell


def _measure_a_few_frames(figures: dict, tmp_path: Path) -> None:
    for backend in ("native", "torch"):
        configs = [TrialConfig.of(trial=k, backend=backend, population=5, generations=0) for k in range(2)]
        batch = Batch.build(configs, [tmp_path / backend / f"t{k}" for k in range(2)], resume=False)
        genomes = batch.optimizer.ask()
        batch.evaluation.start()
        for frame in range(12):
            batch.sim.step(batch.controller.control(batch.sim, frame, genomes), check=False)
            batch.evaluation.record()
        stable = batch.evaluation.stable_frames()
        assert isinstance(stable, torch.Tensor) == (backend == "torch")
        figures[backend] = [np.asarray(x, dtype=float) for x in (stable, *batch.evaluation.figures())]
