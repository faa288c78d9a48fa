"""The 3-D replay page (evolution.replay.viewer): geometry and kinematics against Pinocchio and the
simulator, and the page itself in headless Chromium with the network shut off."""
from __future__ import annotations

import json
import re
import shutil
import subprocess

import numpy as np
import pytest
import torch

from dynamics import Simulator
from evolution.trial.recording import FILE as RECORDING
from evolution.replay.walk import main as replay_main
from evolution.trial.run import TrialConfig, run_trial
from evolution.replay.viewer import link_poses, robot_parts

CHROMIUM = shutil.which("chromium")
WINDOW = (1000, 700)


def test_parts_are_the_urdf_shapes(mantis):
    parts = robot_parts(mantis)
    # Mantis: a body box, per leg three boxes and a foot sphere (legs have visuals only).
    kinds = sorted(type(p.shape).__name__ for p in parts)
    assert kinds == ["Box"] * 19 + ["Sphere"] * 6
    body = next(p for p in parts if p.link == "base_link")
    assert body.shape.lower({})["width"] == pytest.approx(2.4)
    feet = [p for p in parts if type(p.shape).__name__ == "Sphere"]
    assert all(p.shape.radius == pytest.approx(0.15) for p in feet)


def test_meshes_are_drawn(solo12):
    import xml.etree.ElementTree as ET

    parts = robot_parts(solo12)   # solo12's links are STL meshes, which Pinocchio loads
    visuals = ET.fromstring(solo12.path.read_bytes()).findall("link/visual")
    assert len(parts) == len(visuals)
    assert all(type(p.shape).__name__ == "TriangularMeshGeometry" and len(p.shape.vertices) > 100 for p in parts)


def test_link_poses_match_the_simulator(mantis):
    sim = Simulator(mantis)
    rng = np.random.default_rng(3)
    for _ in range(10):
        sim.step(mantis.middle_configuration() + rng.uniform(-0.2, 0.2, mantis.n_joints))
    poses = link_poses(mantis, mantis.foot_frames, sim.base_pose().numpy(), sim.joint_positions().numpy())
    np.testing.assert_allclose(poses[0, :, :3], sim.foot_positions()[0].numpy(), atol=1e-12)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A short real trial with --record, and its best evaluation written as a page."""
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("trial")
    run_trial(TrialConfig.of(population=5, generations=0), out, record=True)
    page = out / "replay.html"
    assert replay_main([str(out), "--recorded", "--html", str(page)]) == 0
    with np.load(out / RECORDING, allow_pickle=False) as saved:
        return out, page, {k: saved[k] for k in saved.files}


def test_recording_is_one_evaluation(recorded):
    out, page, rec = recorded
    frames = len(rec["times"])
    assert frames == 470 + 1     # an evaluation window of the reference preset and its start
    assert rec["base_pose"].shape == (frames, 7) and rec["contact_forces"].shape == (frames, 6, 3)
    moved = np.linalg.norm(rec["base_pose"][-1, :2] - rec["base_pose"][0, :2])
    log = np.loadtxt(out / "log.csv", delimiter=",", skiprows=1)
    assert moved == pytest.approx(float(rec["distance"]), abs=1e-12)
    assert float(rec["distance"]) == pytest.approx(log[:, 2].max(), abs=1e-12)   # the best one
    # a 15 s replay, every script inlined, well under 10 MB
    assert page.stat().st_size < 10e6
    html = page.read_text()
    assert not re.search(r"<(script|link|img|iframe)\b[^>]*\b(src|href)\s*=", html, re.IGNORECASE)


def test_the_same_replay_is_the_same_bytes(recorded, tmp_path):
    """A replay page depends on the recording alone (meshcat would name each shape by the clock),
    so a study's report is the same bytes when its trials are."""
    out, page, _ = recorded
    again = tmp_path / "again.html"
    assert replay_main([str(out), "--recorded", "--html", str(again)]) == 0
    assert again.read_bytes() == page.read_bytes()


def _chromium(url: str, *how: str) -> subprocess.CompletedProcess:
    """Headless Chromium with every address outside the machine unreachable."""
    return subprocess.run(
        [CHROMIUM, "--headless", "--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
         f"--window-size={WINDOW[0]},{WINDOW[1]}", "--virtual-time-budget=4000",
         "--host-resolver-rules=MAP * ~NOTFOUND", "--proxy-server=127.0.0.1:9", "--proxy-bypass-list=<-loopback>",
         *how, url], capture_output=True, text=True, timeout=120)


def _status(url: str) -> dict:
    done = _chromium(url, "--dump-dom")
    found = re.search(r'<pre id="replay-status"[^>]*>(.*?)</pre>', done.stdout, re.DOTALL)
    assert found and found.group(1), f"the page wrote no status; chromium said: {done.stderr[-2000:]}"
    return json.loads(found.group(1).replace("&quot;", '"').replace("&amp;", "&"))


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (apt-get install chromium); "
                                             ".ci/run installs it")
def test_page_in_a_browser(recorded, tmp_path):
    from PIL import Image

    out, page, rec = recorded
    url = page.resolve().as_uri()
    end = _status(url + "#t=end")
    assert end["errors"] == []
    assert end["frame"] == len(rec["times"]) - 1
    # what the browser drew at the last frame is where the robot was in the run
    np.testing.assert_allclose(end["base"], rec["base_pose"][-1, :3], rtol=0, atol=1e-9)
    assert end["time"] == pytest.approx(rec["times"][-1] - rec["times"][0], abs=1e-9)

    playing = _status(url)   # with no time given, the page plays from the start (how far it
    assert playing["errors"] == [] and playing["playing"]   # got depends on the machine's load)

    start = _status(url + "#t=0")
    assert start["errors"] == [] and start["frame"] == 0 and not start["playing"]
    x0, y0, x1, y1 = (int(round(v)) for v in start["robot_box"])
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, WINDOW[0]), min(y1, WINDOW[1])
    assert x1 - x0 > 50 and y1 - y0 > 50, f"the robot is hardly on screen: {start['robot_box']}"
    shots = []
    for name, fragment in (("robot", "#t=0"), ("empty", "#t=0&hide=robot")):
        png = tmp_path / f"{name}.png"
        _chromium(url + fragment, f"--screenshot={png}")
        shots.append(np.asarray(Image.open(png).convert("RGB"), dtype=np.int16)[y0:y1, x0:x1])
    changed = np.abs(shots[0] - shots[1]).max(axis=2) > 40
    assert changed.mean() > 0.1, f"only {changed.mean():.1%} of the robot's region differs from the empty scene"


def test_bad_sources_end_in_one_line(recorded, tmp_path, capsys):
    out, page, rec = recorded
    bad = tmp_path / "short.npz"
    with np.load(out / "best.npz", allow_pickle=False) as saved:
        arrays = {k: saved[k] for k in saved.files}
    arrays["genome"] = arrays["genome"][:10]
    np.savez(bad, **arrays)
    cases = [([str(tmp_path / "missing.npz")], "missing.npz"),
             ([str(out / "best.npz"), "--arm", "first54"], "first54"),
             ([str(bad), "--html", str(tmp_path / "x.html")], "10 genes")]
    for argv, named in cases:
        with pytest.raises(SystemExit) as stop:
            replay_main(argv)
        assert stop.value.code == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and named in err, err
    assert not (tmp_path / "x.html").exists()


def test_study_data_holds_one_replay_per_arm(tmp_path, capsys):
    from benchmarks.analysis import figure_data
    from benchmarks.analysis.tables import RESULT_COLUMNS, results_row, write_csv
    from benchmarks.harness.study import load_study
    from evolution.replay.viewer import write_html

    torch.set_num_threads(1)
    (tmp_path / "tiny.toml").write_text('trials = 2\narms = ["scope-6x9", "first54"]\n'
                                        "[settings]\ngenerations = 0\npopulation = 5\n")
    out = tmp_path / "study"
    tasks = load_study(config=tmp_path / "tiny.toml").tasks(out)
    table = [results_row(t, run_trial(t.config, t.out), out) for t in tasks]
    write_csv(out / "results.csv", RESULT_COLUMNS, table)
    figure_data.compute(out, tasks, table)
    replays = figure_data.read(out).replays
    assert [r["meta"]["arm"] for r in replays] == ["scope-6x9", "first54"]
    for replay in replays:
        meta = replay["meta"]
        row = max((r for r in table if r["arm"] == meta["arm"]), key=lambda r: r["final_best"])
        assert meta["dir"] == row["dir"] and meta["final_best"] == float(row["final_best"])
        assert 0 < write_html(tmp_path / "page.html", tasks[0].config.load_robot(), replay) < 10e6
    # the command line, given the study and an arm, replays the same trial
    meta = replays[-1]["meta"]
    assert replay_main([str(out), "--arm", meta["arm"], "--seconds", "15.04"]) == 0
    assert f"walked {meta['distance']:.3f} m" in capsys.readouterr().out
