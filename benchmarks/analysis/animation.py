"""A GIF of a recorded walk: the robot as a 3-D stick figure, from its base pose and joints.

Link origins come from Pinocchio's forward kinematics on the robot's own model, so any URDF
that dynamics.load_robot reads is drawn the same way: each leg a polyline from its first
joint through the others to the foot, the body a polygon through the legs' first joints.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import io  # noqa: E402

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402
from PIL import Image  # noqa: E402

from evolution.io.files import write_bytes  # noqa: E402

__all__ = ["GIF_SIZE", "GIF_FPS", "stick_points", "walk_gif"]

GIF_DPI, GIF_INCHES, GIF_FPS = 80, (6.0, 5.0), 8
GIF_SIZE = (round(GIF_INCHES[0] * GIF_DPI), round(GIF_INCHES[1] * GIF_DPI))  # pixels


def stick_points(robot, base_pose, joint_positions) -> np.ndarray:
    """(T, legs, jpl + 1, 3): per frame and leg, its joints' origins and then its foot.

    base_pose (T, 7): xyz and quaternion xyzw (pinocchio's free-flyer order);
    joint_positions (T, n_joints) in robot.joint_names order.
    """
    model = robot.model
    data = model.createData()
    ids = [[model.getJointId(name) for name in leg] for leg in robot.legs]
    base_pose, joint_positions = np.asarray(base_pose, float), np.asarray(joint_positions, float)
    out = np.empty((len(base_pose), robot.n_legs, robot.joints_per_leg + 1, 3))
    q = pin.neutral(model)
    for t, (pose, joints) in enumerate(zip(base_pose, joint_positions)):
        q[:7] = pose
        q[robot.q_index] = joints
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        for leg, (leg_ids, foot) in enumerate(zip(ids, robot.foot_frames)):
            out[t, leg, :-1] = [data.oMi[j].translation for j in leg_ids]
            out[t, leg, -1] = data.oMf[foot].translation
    return out


def walk_gif(robot, recording: dict, path, seconds: float | None = None, title: str = "") -> int:
    """Write the walk of `recording` (evolution.replay's dict) to `path`; returns the frame count.

    Only the first `seconds` are drawn (default: all), at GIF_FPS frames per second of
    simulated time; the camera follows the body and the ground shows its track.
    """
    times = np.asarray(recording["times"], float)
    end = len(times) if seconds is None else int(np.searchsorted(times, times[0] + seconds, "right"))
    dt = float(np.median(np.diff(times))) if len(times) > 1 else 1.0
    picked = np.arange(0, max(end, 1), max(1, round(1.0 / (GIF_FPS * dt))))
    points = stick_points(robot, np.asarray(recording["base_pose"])[picked],
                          np.asarray(recording["joint_positions"])[picked])
    base = np.asarray(recording["base_pose"])[picked, :3]
    hips = points[0, :, 0, :2] - base[0, :2]
    order = np.argsort(np.arctan2(hips[:, 1], hips[:, 0]))  # body outline around its centre
    reach = 1.2 * max(np.abs(points[0, :, :, :2] - base[0, :2]).max(), 0.5)
    height = 1.2 * max(points[..., 2].max(), 0.5)

    fig = plt.figure(figsize=GIF_INCHES, dpi=GIF_DPI)
    ax = fig.add_subplot(projection="3d")
    legs = [ax.plot([], [], [], "o-", color="tab:blue", lw=2, ms=3)[0] for _ in range(robot.n_legs)]
    body = ax.plot([], [], [], "-", color="k", lw=3)[0]
    track = ax.plot([], [], [], "-", color="tab:orange", lw=1)[0]
    ax.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
    ax.set_box_aspect((1, 1, height / (2 * reach)))

    def draw(k):
        c = base[k]
        for line, leg in zip(legs, points[k]):
            line.set_data_3d(leg[:, 0], leg[:, 1], leg[:, 2])
        ring = points[k, order, 0]
        ring = np.vstack([ring, ring[:1]])
        body.set_data_3d(ring[:, 0], ring[:, 1], ring[:, 2])
        track.set_data_3d(base[: k + 1, 0], base[: k + 1, 1], np.zeros(k + 1))
        ax.set(xlim=(c[0] - reach, c[0] + reach), ylim=(c[1] - reach, c[1] + reach), zlim=(0, height))
        moved = np.linalg.norm(c[:2] - base[0, :2])
        ax.set_title(f"{title}t = {times[picked[k]] - times[0]:5.1f} s, {moved:.2f} m from the start",
                     fontsize="small")

    # Each frame drawn once, as PillowWriter grabs it, and the frames handed to Pillow
    # (FuncAnimation.save under Agg draws every frame twice: once to show it, once to grab it).
    frames = []
    for k in range(len(picked)):
        draw(k)
        rgba = io.BytesIO()
        fig.savefig(rgba, format="rgba", dpi=GIF_DPI)
        # opaque (a white figure): RGB quantises to the GIF's palette better than RGBA does
        frames.append(Image.frombuffer("RGBA", GIF_SIZE, rgba.getbuffer(), "raw", "RGBA", 0, 1).convert("RGB"))
    plt.close(fig)
    gif = io.BytesIO()
    frames[0].save(gif, format="GIF", save_all=True, append_images=frames[1:], duration=int(1000 / GIF_FPS), loop=0)
    write_bytes(path, gif.getvalue())
    return len(picked)
