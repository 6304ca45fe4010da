"""The paper's published numbers (Sect. 4), in one place: the starting guess of the gait
design, the model demo and the README comparison read them from here."""

from __future__ import annotations

import numpy as np

from asym_biped_env.coordinates import Stance

__all__ = ["PRE_IMPACT", "ALPHA_LEFT_MIDDLE", "RESULTS", "PAPER_PERTURBATION", "PAPER_WALK_STEPS"]

# The initial deviation of Figs. 6-7 from the fixed point z_2*, in the section coordinates
# (q2 rad, dtheta rad/s, dq2 rad/s): 0.01 rad on the underactuated variable and 0.05 rad/s on
# each underactuated velocity. The env's reset box, the evaluation's scales and the LQR's
# units are multiples of it.
PAPER_PERTURBATION = np.array([0.01, 0.05, 0.05])
PAPER_PERTURBATION.setflags(write=False)
# Fig. 6 walks 25 cycles of two steps: the length of an episode, a walk and an evaluation.
PAPER_WALK_STEPS = 50

# Nominal pre-impact states x1^- (end of left support) and x2^- (end of right support), as
# (q, dq). The paper prints the right-support velocity under the label q2^- (a typo).
PRE_IMPACT = {
    Stance.LEFT: (
        np.array([-0.333, -0.027, 0.360, -0.293, 0.064, 0.038, -0.506, 0.212]),
        np.array([-1.184, -0.477, 0.099, 0.278, -0.100, 0.099, 1.398, 0.0]),
    ),
    Stance.RIGHT: (
        np.array([-0.365, 0.041, 0.229, -0.391, -0.055, -0.009, -0.881, 0.167]),
        np.array([-0.420, 0.487, -1.941, -1.128, 0.861, 0.407, -2.477, -1.674]),
    ),
}
for _q, _dq in PRE_IMPACT.values():
    _q.setflags(write=False)
    _dq.setflags(write=False)

# The middle Bezier coefficients of left support (degree 5), alpha_{1,2} and alpha_{1,3}
# (one row per coefficient, joints q3..q8).
ALPHA_LEFT_MIDDLE = np.array([[0.997, -1.978, -0.22, 0.455, -0.51, 0.24],
                              [1.078, -0.893, 0.01, 0.299, -0.923, 1.564]])
ALPHA_LEFT_MIDDLE.setflags(write=False)

# Closed-loop figures: spectral radii of the restricted Poincare map with the heuristic and
# the actuated outputs, Eq. 42 with m1 = m2 = 4, and the fall of the actuated outputs.
RESULTS = {"rho_A_heuristic": 5.264, "rho_A_actuated": 26.217, "m1": 4.0, "m2": 4.0, "rho_Ae": 0.329,
           "actuated_outputs_fall_within_steps": 3}
