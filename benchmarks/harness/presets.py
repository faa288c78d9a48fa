"""The study presets: each one's arms, trials and settings (PRESETS), and why the larger ones are
as large as they are (DESIGNS, which the report prints). A study file starts from one of them
(`extends`, `--preset`; benchmarks.harness.study reads it).
"""
from __future__ import annotations

from dynamics import MANTIS_URDF
from evolution.trial.protocols import PROTOCOLS

__all__ = ["PRESETS", "DEFAULT_PRESET", "DESIGNS"]

# The authors' scale (method section 7: `reference`, `paper`), the published studies (docs/results/)
# and a smoke run (`quick`) that checks the pipeline.
PRESETS = {
    "quick": {
        "seed": 0, "trials": 3,
        "arms": ["scope-6x9", "scope-6x9-p50", "scope-3x18", "scope-3x18-p50", "first54", "sum", "current"],
        "settings": {"protocol": "reference", "generations": 6, "population": 10},
    },
    # The first real answer, sized to run in about an hour (docs/results/medium/report.md):
    # the keeps at sparsity 0 and the sparsities at 6x9, against the three baselines, without
    # and with sensor noise. Noise 0.035 rad is half the median spread (standard deviation over
    # an evaluation, 0.069 rad) of an evolved gait's joint readings: a signal-to-noise ratio of
    # 2 on each raw reading. 30 trials per arm: the pilot's spread (log standard deviation 0.30
    # of the best distance at generation 200) resolves a 25 % difference at 80 % power.
    "medium": {
        "seed": 0, "trials": 30,
        "arms": ["scope-6x9", "scope-3x18", "scope-2x27", "scope-6x18-dense", "scope-6x9-p50", "scope-6x9-p90",
                 "first54", "sum", "current"],
        "settings": {"protocol": "reference", "generations": 200, "population": 100, "sensor_noise": [0.0, 0.035]},
    },
    "long": {
        "seed": 0, "trials": 30, "arms": ["scope-6x9", "first54", "current"],
        "settings": {"protocol": "reference", "generations": 5000, "population": 100, "sensor_noise": 0.0},
    },
    "optimizers": {
        "seed": 0, "trials": 20, "arms": ["scope-6x9", "first54", "current"],
        "settings": {"protocol": "reference", "generations": 1000, "population": 100, "sensor_noise": 0.0,
                     "optimizer": ["ssga", "cmaes", "map-elites"]},
    },
    "reference": {
        "seed": 0, "trials": 500, "arms": ["scope-6x9", PROTOCOLS["reference"].baseline],
        "settings": {"protocol": "reference", "generations": 5000, "population": 100},
    },
    "paper": {
        "seed": 0, "trials": 500, "arms": ["scope-6x9", PROTOCOLS["paper"].baseline],
        "settings": {"protocol": "paper", "generations": 5000, "population": 100},
    },
    # A robot that breaks and keeps walking: undamaged, a middle leg lost, a front leg at 30 % of
    # its torque, each struck after 1,000 of 2,000 generations (method section 9).
    "damage": {
        "seed": 0, "trials": 20, "arms": ["scope-6x9", "first54", "current"],
        "settings": {"protocol": "reference", "generations": 2000, "population": 100, "sensor_noise": 0.0,
                     "damage": ["", "lost:LM@gen=1000", "weak:RA:0.3@gen=1000"]},
    },
    # Does SCOPE's benefit carry over to other bodies? The Mantis and three quadrupeds of
    # example-robot-data, each with its default keep (the arm `scope`), righted after a fall.
    "robots": {
        "seed": 0, "trials": 20, "arms": ["scope", "first54", "current"],
        "settings": {"protocol": "reference", "generations": 1000, "population": 100, "sensor_noise": 0.0,
                     "robot": [str(MANTIS_URDF), *(f"package://example-robot-data/robots/{p}" for p in (
                         "solo_description/robots/solo12.urdf", "go1_description/urdf/go1.urdf",
                         "a1_description/urdf/a1.urdf"))],
                     "on_fall": "right", "fall_scores_zero": True},
    },
}
DEFAULT_PRESET = "quick"
# Why a preset is as large as it is: the report prints it.
DESIGNS = {
    "medium": (
        "Nine arms: the keeps 6x9, 3x18, 2x27 and 6x18-dense at sparsity 0, and 6x9 at sparsities 50 "
        "and 90 (one factor at a time around the paper's arm: crossing all twelve would leave 18 trials "
        "per arm in the same budget), against the three baselines; sensor noise 0 and 0.035 rad, half the median "
        "standard deviation (0.069 rad) of an evolved gait's joint readings over an evaluation, a "
        "signal-to-noise ratio of 2 on each raw reading. 200 generations of population 100 (the authors' "
        "population; their mean curves part after about 150 generations). n = 30 trials per arm and "
        "setting: in a pilot (8 trials each of scope-6x9, first54, sum and current) the best distance at "
        "generation 200 had a log standard deviation of 0.30 (pooled; 0.16 to 0.40 by arm), so a rank "
        "test at alpha 0.05 with 80 % power resolves a ratio of exp(0.30 sqrt(2 (1.96 + 0.84)^2 / "
        "(0.955 n))) = 1.25, a 25 % difference. Resolving 15 % would take n = 76, 2.5 times this study's "
        "270,000 evaluations."),
    "long": (
        "The paper's run length: 5,000 generations of population 100 (10,100 evaluations per trial), "
        "the reference protocol, no sensor noise. Three arms: scope-6x9, first54 (the authors' baseline "
        "as their code runs it) and current (the baseline that tied with scope-6x9 in the medium study); "
        "sum is left out, as it lost to every other arm there and a fourth arm costs a third more. "
        "n = 30 trials per arm: the authors' final-best log standard deviations are 0.19 (SCOPE) and 0.39 "
        "(baseline), 0.31 pooled (the medium study's pilot gave 0.30 at generation 200), so the paper's "
        "one-sided rank test at alpha 0.05 with 80 % power resolves a ratio of exp(0.31 sqrt(2 (1.645 + "
        "0.84)^2 / (0.955 n))) = 1.22. The authors' own ratio at generation 5,000 is 1.17 (their mean "
        "best-so-far curves), which would take n = 50 per arm. 909,000 evaluations in all, 16 CPU hours at "
        "the 63 ms per evaluation that the optimizers study's first part measured, so the study runs in "
        "parts that publish their finished trials as records (python -m benchmarks.harness.publish --records) and continue from them on any machine."),
    "damage": (
        "Does a controller that reads its own pose history walk on when a leg fails, and does evolution "
        "on a robot that is never reset recover? scope-6x9, first54 and current, the SSGA, the reference "
        "protocol, no sensor noise, 2,000 generations of population 100 (4,100 evaluations, 17 hours of "
        "the robot's life), each arm undamaged, with its middle left leg LM lost and with its front right "
        "leg RA at 30 % of its torque, the damage striking after generation 1,000. n = 20 per cell, as the "
        "optimizers study: at its log standard deviation of 0.31 a one-sided rank test with 80 % power "
        "resolves a ratio of 1.28 at alpha 0.05. 738,000 evaluations: about 13 CPU hours at the 63 ms "
        "per evaluation of the optimizers study, so it runs in parts published as records."),
    "robots": (
        "Does SCOPE's benefit carry over to other bodies? The Mantis (6 legs x 3 joints, the authors' raw "
        "gait space at 0.5 Hz) and three quadrupeds of example-robot-data (solo12, go1 and a1, 4 legs x 3 "
        "joints, the stance gait space at the Mantis' Froude number), each run with `scope` (its default "
        "keep: a row per leg, all of the leg's features; 6x9 on the Mantis, 4x9 on a quadruped), first54 "
        "and current, by the SSGA, the reference protocol, no sensor noise. A robot that fell is righted in "
        "its stance and the evaluation scores 0, the same rules for every body, so that a quadruped that "
        "tips over goes on learning. 1,000 generations of population 100 (2,100 evaluations per trial), "
        "n = 20 per cell, as the optimizers study: at its log standard deviation of 0.31 a one-sided rank "
        "test with 80 % power resolves a ratio of 1.28 at alpha 0.05. 504,000 evaluations, run in parts "
        "published as records. The quadrupeds come from the example-robot-data package (the test extra), "
        "named package://example-robot-data/..., so the study file reruns on any machine that has it."),
    "optimizers": (
        "Does SCOPE's benefit carry over to other optimizers? scope-6x9, first54 and current, "
        "each run by the SSGA, CMA-ES (cmaes; full CMA on the 108 genes of scope-6x9 and current, the "
        "separable variant on first54's 5,400) and MAP-Elites (pyribs, over the stability ratio), "
        "the reference protocol, no sensor noise. Every optimizer gets the SSGA's budget of 1,000 "
        "generations of population 100, 2,100 evaluations per trial: 116 CMA-ES generations on 108 "
        "genes (lambda 18), 72 on 5,400 (lambda 29), and 31 MAP-Elites batches of 64 after its 100 "
        "initial genomes. n = 20 trials per arm and optimizer: with the log standard deviation of the "
        "best distance at 0.31 (the long study's pooled figure; the medium pilot's 0.30), a one-sided "
        "rank test with 80 % power resolves a ratio of exp(0.31 sqrt(2 (1.645 + 0.84)^2 / (0.955 n))) "
        "= 1.28 at alpha 0.05, and 1.40 at Holm's strictest threshold of the nine comparisons (SCOPE "
        "against two baselines within each of three optimizers, and scope-6x9's three pairs of optimizers, "
        "two-sided; z = 2.54). 378,000 evaluations: at the "
        "63 ms of CPU per evaluation that its first part measured (result.json's cpu_seconds_per_evaluation; "
        "lockstep batches of 10), 6.6 CPU hours, so the study runs in parts that "
        "publish their finished trials as records (python -m benchmarks.harness.publish --records)."),
}
