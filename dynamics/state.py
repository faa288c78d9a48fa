"""The backend contract, the Pinocchio way: a backend is an immutable model of B robots (robot,
contact, servo, substep) with `step(state, targets, substeps) -> State`; the `Simulator` owns
the `State` and replaces it after each frame. Arrays are numpy for the native backend and
tensors for the torch backend; nothing outside a backend writes into them.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

# The last-resort guard against a runaway frame, alike in every backend: a robot whose frame
# ends with a speed above SUSPECT_SPEED (twice the motors' top speed) or a non-finite state
# redoes that frame from its start with substeps REFINE times finer; the frames redone are
# counted in State.refined and logged by the trial loop. (At 50 m/s, while the base's linear
# velocity still turned with its frame, a `sum` trial of the pilot study was flung 80 m high
# over frames that each stayed below it: tests/data/runaway_frames.npz.) No frame of 100
# random-genome evaluations of the Mantis is redone now (45 of 47,000 were, while a slipping
# foot's constant friction force could throw it back at tens of m/s within one substep).
REFINE = 4
SUSPECT_SPEED = 20.0   # m/s or rad/s
# ... or whose contact sphere ends a substep deeper than this in the ground. Before the
# speculative broadphase (contact.py) a foot swung down at 4 m/s was seen above the ground at a
# 16 ms substep's start and ended it 6 cm in, and one in the ground that was leaving at the
# start had no force however the servos then drove it in: random sinusoidal gaits redid 128 of
# 1,000 frames at 16 ms, now none (python -m benchmarks.speed.redo).
SUSPECT_DEPTH = 0.015  # m

# The substep's implicit solve (contact.py) is a convex minimisation: Newton iterations, each
# step of length 1 if the objective still falls there, else to the objective's minimum along it:
# the root in (0, 1) of its slope (from the forces, not its value, whose rounding hides the last
# digits), which is monotone and piecewise linear, by at most LINE_SEARCH steps of false position
# (Illinois rule). The first Newton step continues each servo torque from its piece at the last
# substep's end (within the limit at a frame's start): with the Webots servos' gain of 1e5 N m s
# the pieces at x = 0 are mostly wrong, which cost a solve or two (4.8 solves a substep with
# halvings from x = 0's pieces, 3.2 now, random gaits). The native backend stops once a Newton step
# is below NEWTON_TOLERANCE m/s or rad/s (Newton's quadratic range: the next would be below
# rounding), or lands on the pieces it was built on with no slip force turning with the velocity
# (it then solved the objective there exactly); the torch twin stops each robot by the same two
# rules on a CPU, and does them all on a GPU or compiled (no host sync). 30: the
# speculative spheres' kinks cost solves; from random states with feet in and above the ground
# and joints at 3 rad/s (tests/test_law_parity.py) some robots need 21 to 30 (none more, of 48).
NEWTON_ITERATIONS = 30
LINE_SEARCH = 12
NEWTON_TOLERANCE = 1e-12
# The false position stops where the slope is within this fraction of its rise over (0, 1) of 0
# (rounding, alike in both backends' differently ordered sums).
SECANT_SLACK = 1e-9

# Which solve the code above is, for the records of trials (evolution.trial.physics_record): a
# change of the algorithm that keeps every constant moves the trajectories all the same, so a
# resume across it must be refused. 1: the active sets (to 2026-12-13); 2: the convex solve with
# halvings; 3: false position, the first step on the last substep's torque pieces (2026-12-14);
# 4: speculative contact, every sphere's normal law with its full gain, 30 iterations.
SOLVER_REVISION = 4


def solver_record() -> dict:
    """The solve's revision and every constant it runs on (see above)."""
    return {"revision": SOLVER_REVISION, "newton_iterations": NEWTON_ITERATIONS, "line_search": LINE_SEARCH,
            "newton_tolerance": NEWTON_TOLERANCE, "secant_slack": SECANT_SLACK, "refine": REFINE,
            "suspect_speed": SUSPECT_SPEED, "suspect_depth": SUSPECT_DEPTH}


KEYS = ("q", "v", "anchor", "touching", "base_force", "last_force")


@dataclass(frozen=True)
class State:
    q: object            # (B, nq) positions [xyz, quaternion xyzw, joints]
    v: object            # (B, nv) velocities [linear, angular (base frame), joints]
    anchor: object       # (B, F, 2) tangential contact anchors on the ground
    touching: object     # (B, F) bool: the foot sphere was below the ground last substep
    base_force: object   # (B, 3) world-frame force held on the base origin
    last_force: object   # (B, F, 3) ground force on each foot at the end of the last substep
    time: float = 0.0
    refined: np.ndarray | None = None     # (B,) frames redone with finer substeps so far
    min_normal: object = None             # (B,) smallest end-of-substep normal force on a foot over the last frame's substeps (0 if one was off the ground)
    feet: object = None                   # (B, n_feet, 3) foot centres at the last frame's end, from its kinematics

    def replace(self, **changes) -> "State":
        if "q" in changes:   # the feet were read from the old positions
            changes.setdefault("feet", None)
        return replace(self, **changes)
