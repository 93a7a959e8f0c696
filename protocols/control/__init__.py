"""The paper's math: potentials, the APF law, energy, safety constants, lambda, entry and
transition conditions, kinematics, lockstep simulation (pure, vectorised)."""
