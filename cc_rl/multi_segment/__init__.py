"""The arm of S tendon-driven segments (the paper's future work; docs/model.md §7), its layers in
one package: ``kinematics`` (piecewise constant curvature, :class:`~cc_rl.multi_segment.kinematics.SegmentedArm`),
``ekf`` (the EKF over 3S tendon lengths with trackers at segment ends), ``planner`` (the whole-body
field), ``mpc`` (the cross-entropy MPC over 3S speeds), ``scenarios`` (episodes and their
certificate), ``policies`` (the planners as policies), ``eval`` and ``train`` (the command lines).
The envs are :mod:`cc_rl.envs.multi_segment_arm` and :mod:`cc_rl.envs.multi_segment_vector`."""
