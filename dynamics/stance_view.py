"""How a robot stands in its stance: held still in the project's simulator, and drawn from the
side and from above (`python -m dynamics.robot URDF --hold S --png FILE`)."""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pinocchio as pin

from .simulator import Simulator


def hold(robot, seconds: float = 3.0) -> tuple[float, float, float]:
    """(sink in m, sink as a fraction of the centre of mass's height, tilt in degrees) of the
    base after the robot, set down level in its stance, holds it for `seconds` (native backend)."""
    sim = Simulator(robot, backend="native")
    q = sim.standing_configuration()
    height = pin.centerOfMass(robot.model, robot.model.createData(), q)[2]
    start = float(sim.base_pose()[0, 2])
    for _ in range(max(1, round(seconds / sim.frame))):
        sim.step(robot.stance)
    pose = sim.base_pose()[0].numpy()
    up = 1 - 2 * (pose[3] ** 2 + pose[4] ** 2)   # z of the base's z axis, from its quaternion
    sink = start - float(pose[2])
    return sink, sink / height, math.degrees(math.acos(max(-1.0, min(1.0, up))))


def draw(robot, path: Path) -> None:
    """A PNG of the stance, side (x, z) and top (x, y): the legs joint to joint to foot, the
    feet's support polygon and the centre of mass, set down as the simulator sets it."""
    import matplotlib
    matplotlib.use("Agg")   # files only; no display needed
    import matplotlib.pyplot as plt
    from scipy.spatial import ConvexHull, QhullError

    q = Simulator(robot, backend="native").standing_configuration()
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    com = pin.centerOfMass(robot.model, data, q)
    legs = [np.array([data.oMi[robot.model.getJointId(j)].translation for j in leg] + [data.oMf[f].translation])
            for leg, f in zip(robot.legs, robot.foot_frames)]
    fig, (side, top) = plt.subplots(1, 2, figsize=(10, 4.5))
    for ax, (a, b), title in ((side, (0, 2), "side (x, z)"), (top, (0, 1), "top (x, y)")):
        for name, points in zip(robot.leg_names, legs):
            ax.plot(points[:, a], points[:, b], "-o", ms=3, label=name)
        ax.plot(com[a], com[b], "k*", ms=10, label="centre of mass")
        ax.set_title(title), ax.set_aspect("equal"), ax.grid(alpha=0.3)
    side.axhline(0.0, color="0.4", lw=1)
    feet = np.array([p[-1, :2] for p in legs])
    try:
        hull = feet[ConvexHull(feet).vertices]
        top.fill(hull[:, 0], hull[:, 1], color="0.85", zorder=0, label="support polygon")
    except QhullError:   # fewer than three feet off a line
        pass
    top.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    fig.suptitle(f"{robot.name}: stance {robot.stance_source}", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    partial = path.with_name(path.name + ".partial")
    fig.savefig(partial, format="png", dpi=100)
    plt.close(fig)
    os.replace(partial, path)
