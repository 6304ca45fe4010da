"""``asym-biped demo``: the model at the paper's published pre-impact states (Sect. 4)."""

from __future__ import annotations

import numpy as np

from asym_biped_env.model.biped import BipedModel
from asym_biped_env.params import BipedParams
from asym_biped_env.published import PRE_IMPACT


def run_demo() -> int:
    model = BipedModel(BipedParams())
    print("asym-biped model demo: the paper's published pre-impact states")
    print(f"parameters: {model.params}")
    for stance, (q, dq) in PRE_IMPACT.items():
        foot = model.swing_foot_position(q, stance)
        foot_v = model.swing_foot_velocity(q, dq, stance)
        D = model.mass_matrix(q, stance)
        kin, pot = model.energy(q, dq, stance)
        imp = model.impact(q, dq, stance)
        kin_plus, _ = model.energy(imp.q_plus, imp.dq_plus, imp.stance_plus)
        print(f"\n{stance.name} support, pre-impact:")
        print(f"  swing foot      {np.array2string(foot, precision=4)} m, "
              f"vertical speed {foot_v[2]:+.3f} m/s")
        print(f"  D(q) eigenvalues {np.linalg.eigvalsh(D).min():.2e} .. {np.linalg.eigvalsh(D).max():.2e} kg m^2")
        print(f"  energy          kinetic {kin:.4f} J, potential {pot:.4f} J")
        print(f"  impact impulse  {np.array2string(imp.impulse[:3], precision=4)} N s, "
              f"yaw {imp.impulse[3]:+.2e} N m s")
        print(f"  kinetic energy  {kin:.4f} -> {kin_plus:.4f} J "
              f"({100 * (kin - kin_plus) / kin:.1f} % lost)")
        print(f"  trailing foot   lifts off at {imp.trailing_foot_velocity[2]:+.3f} m/s")
        print(f"  q+  {np.array2string(imp.q_plus, precision=3)}")
        print(f"  dq+ {np.array2string(imp.dq_plus, precision=2)}")
    return 0
