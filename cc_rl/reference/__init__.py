"""The readable numpy references of the paper's model, the definitions the compiled code
(:mod:`cc_rl._nb`) is tested against: :mod:`~cc_rl.reference.kinematics` (constant curvature,
tendon lengths to poses and Jacobians), :mod:`~cc_rl.reference.estimation` (the EKF on filterpy and
the observability check), :mod:`~cc_rl.reference.planner` (the whole-body potential field) and
:mod:`~cc_rl.reference.obstacles` (moving-sphere paths)."""
