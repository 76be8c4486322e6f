"""cc_rl's bundled YAML (scenarios/, hyperparams/, tuned_planner.yaml).

This folder stays at the top of the repository and ships as the data package ``cc_rl.configs``
(see ``pyproject.toml``); code finds it through :func:`cc_rl.resources.config_dir`. No code here.
"""
