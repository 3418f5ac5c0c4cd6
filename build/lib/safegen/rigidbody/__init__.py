"""Rigid-body layer: Pinocchio models -> symbolic CasADi dynamics, regressors, kinematics."""
