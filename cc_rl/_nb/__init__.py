"""cc_rl's compiled maths, one home per concept, shared by the step kernel (:mod:`cc_rl.envs.core`)
and the compiled episode sampler (:mod:`cc_rl.scenarios.compiled`):

* :mod:`~cc_rl._nb.layouts` -- the packed index constants (params, state, info, episode, sampler);
* :mod:`~cc_rl._nb.kinematics` -- backbone point ``p(q, xi)`` and Jacobian;
* :mod:`~cc_rl._nb.linalg` -- 3x3 products, inverse, solve, damped least squares on 9-tuples;
* :mod:`~cc_rl._nb.ekf` -- one EKF step; :mod:`~cc_rl._nb.planner` -- the potential-field command;
* :mod:`~cc_rl._nb.geometry` -- point-to-segment distances and the body clearance;
* :mod:`~cc_rl._nb.lanes` -- the step's body geometry of a block of arms, one per SIMD lane.

Kernels are ``@jit_kernel`` (:mod:`cc_rl._nb.jit`: cached, fastmath OFF); nothing is compiled at import. Each mirrors a
readable numpy reference (:mod:`cc_rl.reference.kinematics`, :mod:`cc_rl.reference.estimation`, :mod:`cc_rl.reference.planner`),
held equal to it by ``tests/test_core.py``.
"""
