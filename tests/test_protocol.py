"""The two protocols of method section 8, frame by frame, and the replay of a saved genome."""
import json

import numpy as np
import pytest

from evolution.trial.controller import GaitController
from evolution.io.files import read_npz
from evolution.replay.walk import replay
from evolution.trial.run import TrialConfig, run_trial


def _record_control(monkeypatch):
    """Record, per control frame, which genome drove it and whether the history grew."""
    seen = []
    original = GaitController.control

    def control(self, sim, frame, genomes):
        before = int(self.history.count[0])
        targets = original(self, sim, frame, genomes)
        seen.append((frame, genomes[0, 0].item(), int(self.history.count[0]) - before))
        return targets

    monkeypatch.setattr(GaitController, "control", control)
    return seen


@pytest.mark.parametrize("preset, takeover, pushes", [("reference", 490, 5), ("paper", 470, 470)])
def test_individuals_take_over_at_a_subepisode_start(preset, takeover, pushes, monkeypatch, tmp_path):
    seen = _record_control(monkeypatch)
    run_trial(TrialConfig.of(protocol=preset, population=5, generations=0), tmp_path)
    frames, first_gene, pushed = map(np.array, zip(*seen))
    assert len(frames) == 5 * 470 and np.array_equal(frames, np.arange(5 * 470))
    genomes = read_npz(tmp_path / "best.npz")  # any saved genome: only the switch frame matters
    switches = frames[1:][first_gene[1:] != first_gene[:-1]]
    # reference: 470-frame windows, 98-frame sub-episodes: the second individual, asked at
    # frame 470, drives from the next sub-episode start, 490 = 5 x 98. paper: aligned.
    assert switches[0] == takeover
    assert pushed[:470].sum() == pushes   # one push per sub-episode (ref) or per frame (paper)
    assert genomes["genome"].shape == (108,)


def test_replay_walks_the_saved_genome(tmp_path):
    run_trial(TrialConfig.of(population=5, generations=0), tmp_path)
    saved = read_npz(tmp_path / "best.npz")
    config = TrialConfig.from_dict(json.loads(str(saved["config"])))
    result = replay(config, saved["genome"], seconds=3.2)
    assert result["base_pose"].shape == (101, 7) and result["joint_positions"].shape == (101, 18)
    assert result["history"].shape == (6, 450)
    moved = np.linalg.norm(result["base_pose"][-1, :2] - result["base_pose"][0, :2])
    assert result["distance"] == pytest.approx(moved)
    again = replay(config, saved["genome"], seconds=3.2)
    assert np.array_equal(again["base_pose"], result["base_pose"])   # a fresh robot each time
    with pytest.raises(ValueError, match="genes"):
        replay(config, saved["genome"][:10], seconds=1.0)
